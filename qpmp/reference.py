"""The report's own figures, to set our results beside (one copy for the library, scripts and tests)."""

from __future__ import annotations

# Tables 4.1 and 4.2 (MATLAB on the report's machine): computational time (s) and number of steps.
REPORTED: dict[str, tuple[float, int]] = {
    "report_elbow": (0.54346, 920),
    "report_baxter": (0.63648, 865),
}
