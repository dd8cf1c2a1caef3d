"""Generate robots/baxter_left.xml from the official Baxter URDF (robots/source/baxter/).

The MJCF keeps the URDF's joint origins, axes, position and velocity limits digit for digit,
turns every collision cylinder of the left arm into a capsule of the same radius around the
same axis segment (a conservative cover of the cylinder), adds the tool frame of
docs/conventions.md (``left_hand`` turned +90° about its x axis), covers the URDF's torso and
pedestal collision meshes (robots/source/baxter/meshes/, binary STL) by static boxes, one per
horizontal slab of the mesh (the exact bounding box of the mesh between two heights), and writes
the allowed-collision list (:mod:`qpmp.allowed_collisions`).

    python tools/build_baxter_left.py            # rewrite robots/baxter_left.xml
    python tools/build_baxter_left.py --check    # exit 1 if the committed file is stale
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from contextlib import suppress
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

import numpy as np

from qpmp.allowed_collisions import with_contact_section
from qpmp.dualquat import quat_from_matrix, rotation

ROOT = Path(__file__).resolve().parents[1]
URDF = ROOT / "robots" / "source" / "baxter" / "baxter.urdf"
OUT = ROOT / "robots" / "baxter_left.xml"

ARM_JOINTS = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
ACCELERATION_SECONDS = 0.5  # acceleration limit = velocity limit / this: full speed in 0.5 s
MESHES = ROOT / "robots" / "source" / "baxter" / "meshes"
INF = float("inf")
# The static bodies' collision meshes (torso frame): the heights (m) that cut them into slabs where
# the cross-section changes (base / shoulder mounts / chest / neck and head; pedestal foot /
# column). Each slab is cut along x into bands of X_BAND, and neighbouring bands are merged while
# their y half-widths differ by at most the body's tolerance (m): one box per merged band
# (docs/conventions.md). The pedestal's, below the arm's usual reach, is coarser (fewer rows).
STATIC_MESHES = {
    "torso": ("base_link_collision.STL", (0.038, 0.218, 0.578), 0.02),
    "pedestal": ("pedestal_link_collision.STL", (-0.644,), 0.15),
}
X_BAND = 0.01


@dataclass
class Joint:
    name: str
    kind: str
    parent: str
    child: str
    xyz: tuple[float, ...]
    rpy: tuple[float, ...]
    axis: tuple[float, ...] | None
    limit: dict[str, float] | None


def _floats(text: str | None) -> tuple[float, ...]:
    return tuple(float(v) for v in (text or "0 0 0").split())


def _rpy_matrix(rpy: tuple[float, ...]) -> np.ndarray:
    r, p, y = rpy
    return rotation("z", y) @ rotation("y", p) @ rotation("x", r)


def _num(x: float) -> str:
    return repr(float(x)) if x != 0.0 else "0"


def _vec(v: object) -> str:
    return " ".join(_num(float(x)) for x in np.asarray(v, dtype=float))


def read_urdf(path: Path) -> tuple[dict[str, Joint], dict[str, list[ET.Element]]]:
    root = ET.parse(path).getroot()
    joints: dict[str, Joint] = {}
    for j in root.findall("joint"):
        origin = j.find("origin")
        axis = j.find("axis")
        limit = j.find("limit")
        parent = j.find("parent")
        child = j.find("child")
        assert parent is not None and child is not None
        joints[child.attrib["link"]] = Joint(
            name=j.attrib["name"],
            kind=j.attrib["type"],
            parent=parent.attrib["link"],
            child=child.attrib["link"],
            xyz=_floats(origin.attrib.get("xyz") if origin is not None else None),
            rpy=_floats(origin.attrib.get("rpy") if origin is not None else None),
            axis=_floats(axis.attrib["xyz"]) if axis is not None else None,
            limit={k: float(v) for k, v in limit.attrib.items()} if limit is not None else None,
        )
    collisions = {link.attrib["name"]: link.findall("collision") for link in root.findall("link")}
    return joints, collisions


def read_inertials(path: Path) -> dict[str, str]:
    """Each link's URDF <inertial> as a MuJoCo <inertial> element: pos, mass, and fullinertia
    (ixx iyy izz ixy ixz iyz) turned from the URDF's inertial frame into the link frame."""
    out = {}
    for link in ET.parse(path).getroot().findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        origin, mass, inertia = inertial.find("origin"), inertial.find("mass"), inertial.find("inertia")
        assert mass is not None and inertia is not None
        xyz = _floats(origin.attrib.get("xyz") if origin is not None else None)
        R = _rpy_matrix(_floats(origin.attrib.get("rpy") if origin is not None else None))
        i = {k: float(v) for k, v in inertia.attrib.items()}
        tensor = np.array(
            [[i["ixx"], i["ixy"], i["ixz"]], [i["ixy"], i["iyy"], i["iyz"]], [i["ixz"], i["iyz"], i["izz"]]]
        )
        t = R @ tensor @ R.T
        full = [t[0, 0], t[1, 1], t[2, 2], t[0, 1], t[0, 2], t[1, 2]]
        value = _num(float(mass.attrib["value"]))
        out[link.attrib["name"]] = f'<inertial pos="{_vec(xyz)}" mass="{value}" fullinertia="{_vec(full)}"/>'
    return out


def _capsules(link: str, collisions: list[ET.Element], indent: str) -> list[str]:
    lines = []
    for k, col in enumerate(collisions):
        cyl = col.find("geometry/cylinder")
        if cyl is None:
            raise ValueError(f"{link}: only cylinder collision geometry is expected")
        origin = col.find("origin")
        o = np.array(_floats(origin.attrib.get("xyz") if origin is not None else None))
        R = _rpy_matrix(_floats(origin.attrib.get("rpy") if origin is not None else None))
        half = 0.5 * float(cyl.attrib["length"]) * R[:, 2]
        name = link if k == 0 else f"{link}_{k}"
        lines.append(
            f'{indent}<geom name="{name}" type="capsule" fromto="{_vec(o - half)} {_vec(o + half)}" '
            f'size="{_num(float(cyl.attrib["radius"]))}"/>'
        )
    return lines


def build(urdf: Path) -> str:
    joints, collisions = read_urdf(urdf)
    inertials = read_inertials(urdf)
    children: dict[str, list[Joint]] = {}
    for j in joints.values():
        children.setdefault(j.parent, []).append(j)

    by_name = {j.name: j for j in joints.values()}
    chain = {"left_arm_mount", "left_hand"} | {by_name[n].child for n in ARM_JOINTS}

    def keep(j: Joint) -> bool:
        # The arm chain down to left_hand, and the fixed helper links that carry collision cylinders.
        return j.child in chain or (j.kind == "fixed" and j.parent in chain and bool(collisions.get(j.child)))

    velocity = [_limit(by_name[n], "velocity") for n in ARM_JOINTS]
    effort = [_limit(by_name[n], "effort") for n in ARM_JOINTS]
    acceleration = [v / ACCELERATION_SECONDS for v in velocity]
    out = [
        "<!--",
        "  qpmp baxter_left: the Rethink Baxter left arm, generated by tools/build_baxter_left.py",
        "  from the official URDF (robots/source/baxter/baxter.urdf, baxter_common commit 6c4b0f37).",
        "  World = torso frame.",
        "  Joint origins, axes, position limits and velocity limits (custom numeric velocity_limit,",
        "  rad/s) are the URDF's. Collision geoms (group 3): each URDF collision cylinder as a capsule",
        "  of the same radius around the same axis segment; the torso and pedestal collision meshes",
        "  covered by static boxes, one per horizontal slab (the slab's exact bounding box, rounded",
        "  out to 0.1 mm). Sites: left_hand (the URDF frame) and tool = left_hand rotated +90 deg",
        "  about its x axis. The <contact> excludes are the allowed-collision list",
        "  (qpmp/allowed_collisions.py). The URDF has no acceleration limits: the custom numeric",
        "  acceleration_limit (rad/s^2, the retiming's default) is twice the velocity limit (full",
        "  speed in 0.5 s), the elbow model's rule; Rethink's MoveIt configuration uses 1.0 with",
        "  velocities capped at 1.0 rad/s. Masses and inertias (<inertial>) and the joint efforts",
        "  (custom numeric effort_limit, N m) are the URDF's; links left out of the chain (cameras,",
        "  range sensor, gripper mounts without collision geometry) carry no mass here.",
        "  Do not edit by hand: rerun the generator.",
        "-->",
        '<mujoco model="baxter_left">',
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option gravity="0 0 0"/>',
        "  <custom>",
        f'    <numeric name="velocity_limit" data="{_vec(velocity)}"/>',
        f'    <numeric name="acceleration_limit" data="{_vec(acceleration)}"/>',
        f'    <numeric name="effort_limit" data="{_vec(effort)}"/>',
        "  </custom>",
        "  <default>",
        '    <joint type="hinge" damping="0.7" armature="0.01"/>',
        '    <geom group="3" contype="0" conaffinity="0" density="500" rgba="0.6 0.15 0.15 1"/>',
        "  </default>",
        "  <worldbody>",
    ]
    for body, (mesh, cuts, tolerance) in STATIC_MESHES.items():
        out.append(f'    <body name="{body}">')
        for k, (lower, upper) in enumerate(static_boxes(read_stl(MESHES / mesh), cuts, tolerance)):
            lower, upper = np.floor(lower * 1e4) / 1e4, np.ceil(upper * 1e4) / 1e4  # out to 0.1 mm
            out.append(
                f'      <geom name="{body}_{k}" type="box" pos="{_vec(np.round((lower + upper) / 2, 5))}" '
                f'size="{_vec(np.round((upper - lower) / 2, 5))}" rgba="0.25 0.25 0.28 1"/>'
            )
        out.append("    </body>")

    def emit(link: str, indent: str) -> None:
        for j in sorted(children.get(link, []), key=lambda j: j.name):
            if not keep(j):
                continue
            q = quat_from_matrix(_rpy_matrix(j.rpy))
            out.append(f'{indent}<body name="{j.child}" pos="{_vec(j.xyz)}" quat="{_vec(q)}">')
            if j.kind == "revolute":
                assert j.axis is not None
                out.append(
                    f'{indent}  <joint name="{j.name}" axis="{_vec(j.axis)}" '
                    f'range="{_num(_limit(j, "lower"))} {_num(_limit(j, "upper"))}"/>'
                )
            elif j.kind != "fixed":
                raise ValueError(f"{j.name}: unsupported joint type {j.kind}")
            if j.child in inertials:
                out.append(f"{indent}  {inertials[j.child]}")
            out.extend(_capsules(j.child, collisions.get(j.child, []), indent + "  "))
            if j.child == "left_hand":
                qt = quat_from_matrix(rotation("x", np.pi / 2))
                out.append(f'{indent}  <site name="left_hand" size="0.01"/>')
                out.append(f'{indent}  <site name="tool" quat="{_vec(qt)}" size="0.01"/>')
            emit(j.child, indent + "  ")
            out.append(f"{indent}</body>")

    emit("torso", "    ")
    out += ["  </worldbody>", "</mujoco>", ""]
    return with_contact_section("\n".join(out))


def static_boxes(
    triangles: np.ndarray, cuts: tuple[float, ...], tolerance: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes (lower, upper corners) covering the mesh: per slab between consecutive heights, x bands
    of X_BAND merged while their y half-widths stay within ``tolerance``, each the exact bounding
    box of the mesh in its region (:func:`region_box`)."""
    heights = [-INF, *cuts, INF]
    boxes = []
    for z0, z1 in pairwise(heights):
        lo, hi = region_box(triangles, (-INF, -INF, z0), (INF, INF, z1))
        edges = [*np.arange(lo[0], hi[0], X_BAND)[1:], INF]
        bands, start = [], -INF
        for x in edges:
            with suppress(ValueError):  # a band with no surface has no box
                bands.append(((start, x), region_box(triangles, (start, -INF, z0), (x, INF, z1))))
            start = x
        group = [bands[0]]
        for band in bands[1:]:
            widths = [b[1][1][1] - b[1][0][1] for b in [*group, band]]
            if max(widths) - min(widths) <= 2 * tolerance:
                group.append(band)
                continue
            boxes.append(region_box(triangles, (group[0][0][0], -INF, z0), (group[-1][0][1], INF, z1)))
            group = [band]
        boxes.append(region_box(triangles, (group[0][0][0], -INF, z0), (group[-1][0][1], INF, z1)))
    return boxes


def read_stl(path: Path) -> np.ndarray:
    """Triangles (m, 3, 3) of a binary STL file."""
    raw = path.read_bytes()
    count = int.from_bytes(raw[80:84], "little")
    record = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
    return np.frombuffer(raw[84 : 84 + record.itemsize * count], dtype=record)["vertices"].astype(float)


def clip_polygon(polygon: list[np.ndarray], axis: int, value: float, keep_below: bool) -> list[np.ndarray]:
    """Sutherland–Hodgman: the part of a convex polygon on one side of the plane ``x[axis] = value``."""
    out: list[np.ndarray] = []
    for k, a in enumerate(polygon):
        b = polygon[(k + 1) % len(polygon)]
        a_in = (a[axis] <= value) if keep_below else (a[axis] >= value)
        b_in = (b[axis] <= value) if keep_below else (b[axis] >= value)
        if a_in:
            out.append(a)
        if a_in != b_in:
            out.append(a + (value - a[axis]) / (b[axis] - a[axis]) * (b - a))
    return out


def region_box(
    triangles: np.ndarray, lower: tuple[float, ...], upper: tuple[float, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Exact bounding box of the mesh surface inside the region ``lower <= x <= upper`` (±inf
    allowed): every triangle clipped to the region's planes. For a closed mesh this bounds the
    solid in the region too, as the solid's cut faces are bounded by the surface."""
    lo, hi = np.array(lower), np.array(upper)
    inside = np.all((triangles.max(axis=1) >= lo) & (triangles.min(axis=1) <= hi), axis=1)
    points = []
    for tri in triangles[inside]:
        polygon = list(tri)
        for axis in range(3):
            for value, below in ((lo[axis], False), (hi[axis], True)):
                if np.isfinite(value) and polygon:
                    polygon = clip_polygon(polygon, axis, value, below)
        points += polygon
    stacked = np.array(points)
    return stacked.min(axis=0), stacked.max(axis=0)


def _limit(joint: Joint, key: str) -> float:
    if joint.limit is None:
        raise ValueError(f"{joint.name}: no <limit> in the URDF")
    return joint.limit[key]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if robots/baxter_left.xml is stale")
    args = parser.parse_args()
    text = build(URDF)
    if args.check:
        stale = not OUT.exists() or OUT.read_text() != text
        print(f"{OUT.name}: {'stale' if stale else 'up to date'}")
        return 1 if stale else 0
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
