"""MFPC-L1's step in this tree against the same law from another checkout, side by side.

    python -m tools.bench_law_ab OTHER_CHECKOUT [--gap-ms 10] [--rounds 3] [--steps 1200]

The host's speed drifts by 2x within an hour, so two runs minutes apart cannot show a
change of 20 %; here both laws step in one process on the same recorded states of an
in-process circle flight, alternating step by step (the order swapped every step), each
step after the same gap (a sleep, as the companion waits for its next sample; 0 for a
hot loop). OTHER_CHECKOUT's companion/controllers/{mfpc,mfpc_l1,qp}.py are loaded as a
private package (their imports of each other redirected to it; everything else, gains,
CFDL bookkeeping, geometry, comes from this tree), so the two differ only in those
three files. Prints per law and round the median and p99 of the step's thread CPU time
and the median of the steps that rebuilt the model.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import tempfile
import time
from pathlib import Path

from companion.controllers.gains import load_gains
from companion.controllers.mfpc_l1 import MfpcL1Controller
from tools.bench_cold import _p99, recorded

PRIVATE = "_other_controllers"
FILES = ("qp", "mfpc", "mfpc_l1")


def load_other(checkout: Path) -> type:
    """OTHER_CHECKOUT's MfpcL1Controller, from a private copy of its three modules."""
    src = checkout / "companion" / "controllers"
    missing = [f for f in FILES if not (src / f"{f}.py").is_file()]
    if missing:
        raise SystemExit(f"{checkout}: no companion/controllers/{missing[0]}.py")
    pkg = Path(tempfile.mkdtemp(prefix="law-ab-")) / PRIVATE
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in FILES:
        text = (src / f"{name}.py").read_text()
        for other in FILES:
            text = text.replace(f"companion.controllers.{other} import",
                                f"{PRIVATE}.{other} import")
        (pkg / f"{name}.py").write_text(text)
    for loaded in [m for m in sys.modules if m == PRIVATE or m.startswith(PRIVATE + ".")]:
        del sys.modules[loaded]  # a copy loaded before, maybe from another checkout
    sys.path.insert(0, str(pkg.parent))
    spec = importlib.util.find_spec(f"{PRIVATE}.mfpc_l1")
    assert spec is not None
    return importlib.import_module(f"{PRIVATE}.mfpc_l1").MfpcL1Controller  # type: ignore[no-any-return]


def one_round(laws: dict[str, type], pairs: list, gap_s: float) -> dict[str, dict[str, float]]:
    """Per law: median and p99 step (thread CPU us) and the model-rebuilding steps' median."""
    gains = load_gains(controller="mfpc-l1")
    made = {name: cls(gains) for name, cls in laws.items()}
    for law in made.values():
        law.reset(*pairs[0])
    cpu: dict[str, list[float]] = {k: [] for k in made}
    model: dict[str, list[float]] = {k: [] for k in made}
    order = list(made)
    for i, (state, ref) in enumerate(pairs[1:]):
        for name in order if i % 2 else order[::-1]:
            law = made[name]
            if gap_s:
                time.sleep(gap_s)
            before = law.data.samples
            c0 = time.thread_time_ns()
            law.step(state, ref)
            us = (time.thread_time_ns() - c0) / 1e3
            cpu[name].append(us)
            if law.data.samples != before:
                model[name].append(us)
    return {k: {"median": round(statistics.median(cpu[k]), 1),
                "p99": round(_p99(cpu[k]), 1),
                "model": round(statistics.median(model[k]), 1) if model[k] else float("nan")}
            for k in made}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.bench_law_ab",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("other", type=Path, help="another checkout of this project")
    parser.add_argument("--gap-ms", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=1200)
    args = parser.parse_args(argv)
    laws = {"this": MfpcL1Controller, "other": load_other(args.other)}
    pairs = recorded("mfpc-l1", args.steps)
    for rnd in range(args.rounds):
        rows = one_round(laws, pairs, args.gap_ms / 1000.0)
        cells = "  ".join(f"{k}: {r['median']} / p99 {r['p99']} [model {r['model']}]"
                          for k, r in rows.items())
        print(f"round {rnd + 1} (gap {args.gap_ms:g} ms, thread CPU us): {cells}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
