"""The offsets docs/reference.md quotes: the gallery example ``plot_offset`` (a constant
load on the double integrator, error feedback against integral action), run as the site
runs it, its errors written to ``offset.json``.

Every number of the page's section "A constant disturbance" comes from that file
(``tests/test_doc_numbers.py`` compares them). Run from the repository root (seconds)::

    python benchmarks/offset_numbers.py --out docs/reference
"""

from __future__ import annotations

import argparse
import runpy
from pathlib import Path
from typing import Any

import numpy as np

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "plot_offset.py"
#: The last steps the offset is taken over (10 s of T = 0.01 s), as the example prints it.
TAIL = 1000


def offsets() -> dict[str, Any]:
    """Per load (matched, unmatched), link (no delay, links) and remedy (``H = 0``, ``H =
    1``, integral) the mean error ``x1 - r`` over the last :data:`TAIL` steps and its
    largest size there."""
    import matplotlib

    matplotlib.use("Agg")  # the example draws; nothing is shown
    example = runpy.run_path(str(EXAMPLE), run_name="offset_numbers")
    out: dict[str, Any] = {}
    for (kind, link), by_remedy in example["errors"].items():
        for remedy, error in by_remedy.items():
            tail = np.asarray(error[-TAIL:], dtype=float)
            out.setdefault(kind, {}).setdefault(link, {})[remedy] = {
                "mean": float(tail.mean()),
                "max_abs": float(np.abs(tail).max()),
            }
    return {"example": "docs/examples/plot_offset.py", "tail_steps": TAIL, "T": example["T"], "offsets": out}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder of offset.json (docs/reference)")
    args = parser.parse_args(argv)
    from cpsmc.io.output import versions, write_json

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = offsets()
    result["versions"] = versions(())
    write_json(out / "offset.json", result)
    print(f"wrote {out / 'offset.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
