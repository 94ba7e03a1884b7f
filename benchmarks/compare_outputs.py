"""The files two source trees of cpsmc write, compared byte for byte (a refactoring's check).

The same commands run in a fresh interpreter per tree (``PYTHONPATH`` set to the tree,
``PYTHONHASHSEED=0``) in an empty folder each; then every file written is compared.
Figures (PNG) and the fields that measure time or name the tree (``*seconds*``,
``*_ms``, ``*_s``, ``elapsed``, ``version``, ``fingerprint``) are compared after
those fields are dropped: the rest must be identical.

    git worktree add ../cpsmc-base <commit>
    python benchmarks/compare_outputs.py ../cpsmc-base . [--skip-network] [--work DIR] [--out FILE]

Prints one line per file (``same``, ``differs``, ``only in base``/``only in new``) and
exits 1 when any file differs.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

#: The commands, run in order in each tree's folder (``{paper}`` is the shipped paper file).
COMMANDS = [
    ["init", "--plant", "paper", "paper.toml"],
    ["init", "--plant", "double-integrator", "di.toml"],
    ["init", "--plant", "quadruple-tank", "tank.toml"],
    ["check", "--json", "{paper}"],
    ["check", "--json", "di.toml"],
    ["check", "--json", "{constrained}"],
    ["simulate", "{paper}", "--out", "sim", "--log", "--quiet"],
    ["simulate", "{paper}", "--controller", "hold", "--out", "sim_hold", "--quiet"],
    ["simulate", "{paper}", "--baseline", "NPC", "--out", "sim_npc", "--quiet"],
    ["simulate", "{constrained}", "--out", "sim_qp", "--log", "--quiet"],
    ["simulate", "di.toml", "--out", "sim_di", "--quiet"],
    ["reproduce", "--out", "rep", "--quiet"],
    ["reproduce", "--constrained", "--steps", "80", "--out", "rep_qp", "--quiet"],
    ["example", "quadruple-tank", "--steps", "60", "--out", "example", "--quiet"],
    [
        "stability-map",
        "{paper}",
        "--mismatch",
        "0,0.3",
        "--dropout",
        "0,0.4",
        "--runs",
        "20",
        "--out",
        "stab",
        "--quiet",
    ],
    ["analyze", "{paper}", "--out", "an", "--steps", "40", "--runs", "200", "--quiet"],
    ["analyze", "{paper}", "--controller", "hold", "--out", "an_hold", "--steps", "40", "--quiet"],
    ["analyze", "di.toml", "--out", "an_di", "--steps", "40", "--certificate", "--quiet"],
    ["codegen", "{paper}", "--out", "cg"],
    ["codegen", "{constrained}", "--qp", "--out", "cg_qp"],
    ["codegen", "{constrained}", "--qp", "--qp-solver", "osqp", "--out", "cg_osqp"],
    ["codegen", "{paper}", "--nodes", "--out", "cg_nodes"],
    ["design", "di.toml", "--out", "design", "--steps", "30", "--quiet"],
    ["loop", "{paper}", "--steps", "60", "--seed", "3", "--out", "loop", "--nodes", "all-c"],
]
NETWORK = [
    ["network", "{paper}", "--net", "{netspec}", "--steps", "200", "--out", "net"],
    ["fit-channel", "net/delays_ca.txt", "--tau-max", "2", "--rho-max", "2"],
]

#: Fields whose values measure time or name the tree: dropped before JSON is compared.
VOLATILE = re.compile(
    r"(\((us|ms|s)\)|seconds|_ms$|_s$|_us$|time|^elapsed|^version$|fingerprint|^wall|duration|started|finished)"
)
#: Folders of the real loop: its timing decides deadline misses and late packets, so only
#: the layout of what it writes (file names, JSON keys, CSV header) is compared.
TIMED = ("loop",)


def run_tree(tree: Path, folder: Path, commands: list[list[str]]) -> list[str]:
    """Run ``commands`` with ``tree`` on the path, in ``folder``; the log of each."""
    env = {**os.environ, "PYTHONPATH": str(tree.resolve()), "PYTHONHASHSEED": "0", "MPLBACKEND": "Agg"}
    systems = tree.resolve() / "cpsmc" / "model" / "systems"
    names = {
        "paper": str(systems / "paper_example.toml"),
        "constrained": str(systems / "paper_example_constrained.toml"),
        "netspec": str(tree.resolve() / "docs" / "network" / "p2p.toml"),
    }
    logs = []
    for command in commands:
        argv = [part.format(**names) for part in command]
        done = subprocess.run(
            [sys.executable, "-m", "cpsmc", *argv],
            cwd=folder,
            env=env,
            capture_output=True,
            text=True,
            timeout=1800,
        )
        # stdout of check --json is an output too: keep it as a file
        (folder / f"stdout_{len(logs):02d}_{command[0]}.txt").write_text(
            done.stdout.replace(str(tree.resolve()), "TREE")
        )
        last = done.stderr.strip().splitlines()[-1:] if done.returncode else []
        logs.append(f"{done.returncode} {' '.join(command)}" + "".join(f" | {line}" for line in last))
    (folder / "returncodes.txt").write_text("\n".join(logs) + "\n")
    return logs


def _drop_volatile(value):
    if isinstance(value, dict):
        return {k: _drop_volatile(v) for k, v in value.items() if not VOLATILE.search(str(k))}
    if isinstance(value, list):
        return [_drop_volatile(v) for v in value]
    return value


#: Table columns that measure time (``median solve (us)``): dropped from CSV and Markdown tables.
TIMED_COLUMN = re.compile(r"\((us|ms|s)\)|seconds|solve time")


def _drop_timed_columns(text: str, csv_file: bool) -> str:
    """``text`` with the timed columns of its tables removed: a CSV file's by its header, a
    Markdown table's (lines of ``|`` cells) by the header row above its rule."""
    if csv_file:
        rows = list(csv.reader(io.StringIO(text)))
        keep = [i for i, name in enumerate(rows[0]) if not TIMED_COLUMN.search(name)] if rows else []
        return "\n".join(",".join(row[i] for i in keep if i < len(row)) for row in rows)
    out, keep = [], None
    for line in text.splitlines():
        if not line.startswith("|"):
            out.append(line)
            keep = None
            continue
        cells = line.split("|")
        if keep is None:  # the header row of a table
            keep = [i for i, cell in enumerate(cells) if not TIMED_COLUMN.search(cell)]
        out.append("|".join(cells[i] for i in keep if i < len(cells)))
    return "\n".join(out)


def _keys(value):
    if isinstance(value, dict):
        return {k: _keys(v) for k, v in value.items()}
    return None


def comparable(path: Path, tree: Path) -> bytes:
    """The bytes of ``path`` that must not change (figures, times and the tree's own path
    left out)."""
    if path.suffix in {".png", ".pdf", ".svg", ".so", ".o", ".parquet"}:
        return b""  # figures: drawn from the compared numbers; binaries: from the compared sources
    data = path.read_bytes().replace(str(tree.resolve()).encode(), b"TREE")
    if path.parent.name in TIMED or path.name.endswith("_loop.txt"):
        if path.suffix in {".json", ".txt"} and data.startswith(b"{"):
            return json.dumps(_keys(json.loads(data)), sort_keys=True).encode()
        return data.splitlines()[0] if path.suffix == ".csv" else b""
    if path.suffix == ".npz":
        import numpy as np

        with np.load(path) as arrays:
            return b"".join(
                k.encode() + arrays[k].tobytes() for k in sorted(arrays) if not VOLATILE.search(k)
            )
    if path.suffix in {".csv", ".md"} or path.name.startswith("stdout_"):
        try:
            data = _drop_timed_columns(data.decode(), path.suffix == ".csv").encode()
        except UnicodeDecodeError:
            pass
    if b"autogenerated by OSQP on" in data[:300]:
        return re.sub(rb"autogenerated by OSQP on [^\n]*", b"", data)
    if path.suffix == ".json":
        try:
            return json.dumps(_drop_volatile(json.loads(data)), sort_keys=True).encode()
        except ValueError:
            return data
    if path.name.startswith("stdout_"):
        text = data.decode()
        try:
            return json.dumps(_drop_volatile(json.loads(text)), sort_keys=True).encode()
        except ValueError:
            return re.sub(rb"\d+(\.\d+)? ?(ms|s)\b", b"T", data)
    return data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--skip-network", action="store_true", help="leave out cpsmc network (ns-3)")
    parser.add_argument("--work", type=Path, default=None, help="keep the outputs here")
    parser.add_argument("--out", type=Path, default=None, help="also write the verdicts as JSON here")
    parser.add_argument(
        "--only", default=None, help="run only the commands whose words hold this word (a quick check)"
    )
    parser.add_argument(
        "--reuse", action="store_true", help="compare the outputs already in --work without running again"
    )
    args = parser.parse_args(argv)
    commands = COMMANDS + ([] if args.skip_network else NETWORK)
    if args.only is not None:
        commands = [command for command in commands if args.only in command]
    work = args.work or Path(tempfile.mkdtemp(prefix="cpsmc-compare-"))
    folders = {}
    for name, tree in (("base", args.base), ("new", args.new)):
        folder = work / name
        folder.mkdir(parents=True, exist_ok=True)
        if not args.reuse:
            print(f"running {len(commands)} commands in {name} ({tree})", file=sys.stderr, flush=True)
            run_tree(tree, folder, commands)
        folders[name] = folder
    files = {name: {p.relative_to(f) for p in f.rglob("*") if p.is_file()} for name, f in folders.items()}
    bad = 0
    verdicts = {}
    for rel in sorted(files["base"] | files["new"]):
        if rel not in files["new"] or rel not in files["base"]:
            verdicts[str(rel)] = f"only in {'base' if rel in files['base'] else 'new'}"
        else:
            same = comparable(folders["base"] / rel, args.base) == comparable(folders["new"] / rel, args.new)
            verdicts[str(rel)] = "same" if same else "differs"
        bad += verdicts[str(rel)] != "same"
        print(f"{verdicts[str(rel)]}: {rel}")
    if args.out is not None:
        returncodes = {name: (folders[name] / "returncodes.txt").read_text().splitlines() for name in folders}
        args.out.write_text(json.dumps({"files": verdicts, "exit_codes": returncodes}, indent=2) + "\n")
    print(f"{len(files['base'] | files['new'])} files, {bad} differ", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
