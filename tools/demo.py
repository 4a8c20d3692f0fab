"""fw-demo: the main job, run by `make demo`.

For now it flies the emulator's offline circle (the autopilot's own orbit guidance);
it grows into the full MAVLink + MFPC-L1 + monitor demo.
"""

from __future__ import annotations

from sim_vehicle import cli as sim_cli


def main(argv: list[str] | None = None) -> int:
    return sim_cli.main(["--offline", *(argv or [])])


if __name__ == "__main__":
    raise SystemExit(main())
