"""Per-step cost of the step rules, side by side (the same as ``qpmp bench``).

python experiments/bench_step.py [--rounds 5] [--states 200]
"""

from qpmp.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
