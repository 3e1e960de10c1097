"""Why a palm centred on the box face cannot follow the push's Dubins turns: prints JSON.

Quasi-static pushing of the default box (``tacdex.control.placements.Box``) on a table that
supports it at its four footprint corners (as pybullet's box-on-plane contact does), each
carrying a quarter of the weight, with Coulomb friction. For the twist of the box on a turn
of the Dubins path (unit speed along its heading, yaw rate 1 / turning radius) the corners'
friction gives a wrench (f_x, f_y, m_z) at the box centre, which the palm on the rear face
must cancel. By symmetry f_y = 0, so the palm's force is a pure push whose line must pass
``push_offset_mm`` = -m_z / f_x from the face centre. A flat palm centred on the face can
move its centre of pressure only ``palm_half_width_mm`` (half its gel pad across the face);
beyond that the contact rolls onto the palm's rim, and the box turns less than the palm.

Usage: python benchmarks/push_mechanics.py [--radius-m R ...]
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
    from tacdex.control.placements import Box
    from tacdex.control.primitives.push import (
        TURNING_RADIUS_M,
        corner_friction_wrench,
        push_line_offset_m,
    )
    from tacdex.sim.palm_world import PalmWorldConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius-m", type=float, nargs="+", default=[TURNING_RADIUS_M, 0.2, 0.5])
    args = ap.parse_args()
    box = Box()
    a, b = 0.5 * box.size_m[0], 0.5 * box.size_m[1]
    # the push palm's x axis points up (frame_from_z(heading, up)): its y runs across the face
    half_width_mm = 0.5 * PalmWorldConfig().sensor.gel_size_mm[1]
    rows = []
    for r in args.radius_m:
        f_x, f_y, _ = corner_friction_wrench(a, b, 1.0 / r)
        rows.append(
            {
                "turning_radius_m": r,
                "push_offset_mm": round(push_line_offset_m(box.size_m, r) * 1e3, 1),
                "table_side_force_over_push": round(abs(f_y / f_x), 6),
            }
        )
    out = {"box_size_m": list(box.size_m), "palm_half_width_mm": half_width_mm, "turns": rows}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
