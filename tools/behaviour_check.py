"""Record and compare what the project does, to show that a change of structure changed nothing.

Owns: running the shipped command lines over fixed inputs and comparing their outputs. Must not
touch: the code under test (only its command lines, so that the same script runs against an older
checkout: ``--python`` and ``--repo`` point at it).

What is recorded, into ``OUT/``:
- every recorded real-autopilot log (``tests/data/**/*.tlog``, or ``../shared/data`` where the
  checkout has none) replayed through ``python -m companion --master LOG --dry-run``: the events
  (JSON Lines) and the per-sample trace (CSV);
- every shipped scenario (``sitl/scenarios/*.toml``) flown offline by ``python -m sitl run
  --no-plots``: the events (CSV) and the whole trace (npz).

``compare A B`` says, per file, whether the two recordings are the same: events compared field by
field (wall-clock fields left out), traces value by value within ``--rtol`` (0 = bit-identical).
Exit 0 when everything matches, 1 otherwise (each difference named).

    python -m tools.behaviour_check record --out /tmp/after
    python -m tools.behaviour_check record --out /tmp/before --repo ../old --python ../old/.venv/bin/python
    python -m tools.behaviour_check compare /tmp/before /tmp/after
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: profile flown for a log, by the folder it lies in
PROFILE_BY_FOLDER = {"ardupilot-sitl": "ardupilot_quad", "px4-sih": "px4_sih_quadx"}
#: event fields that carry wall-clock time or a host path (not behaviour)
WALL_FIELDS = frozenset({"wall_time", "wall_s", "host_time", "pid", "path", "argv", "version"})


def log_files(repo: Path, data: Path | None = None) -> list[Path]:
    roots = (data,) if data is not None else (repo / "tests" / "data", repo.parent / "shared" / "data")
    for root in roots:
        found = sorted(p for p in root.glob("*/*.tlog") if p.parent.name in PROFILE_BY_FOLDER)
        if found:
            return found
    return []


def record(out: Path, repo: Path, python: str, data: Path | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for log in log_files(repo, data):
        name = f"log_{log.parent.name}_{log.stem}"
        cmd = [python, "-m", "companion", "--master", str(log), "--vehicle",
               PROFILE_BY_FOLDER[log.parent.name], "--dry-run",
               "--events", str(out / f"{name}.events.jsonl"), "--trace", str(out / f"{name}.trace.csv")]
        subprocess.run(cmd, cwd=repo, check=True, capture_output=True)
        print(f"recorded {name}")
    for sc in sorted((repo / "sitl" / "scenarios").glob("*.toml")):
        d = out / f"scenario_{sc.stem}"
        subprocess.run([python, "-m", "sitl", "run", str(sc), "--out", str(d), "--no-plots"],
                       cwd=repo, check=True, capture_output=True)
        print(f"recorded scenario {sc.stem}")


def _checkout_free(value: Any) -> Any:
    """An absolute path as its last two parts: the two recordings come from two checkouts."""
    if isinstance(value, str) and value.startswith("/"):
        return "/".join(Path(value).parts[-2:])
    return value


def _events(path: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    if path.suffix == ".jsonl":
        for line in path.read_text().splitlines():
            if line.strip():
                event = json.loads(line)
                rows.append({k: _checkout_free(v) for k, v in event.items() if k not in WALL_FIELDS})
    else:
        with path.open(newline="") as f:
            rows = [dict(r) for r in csv.DictReader(f)]
    return rows


def _close(a: float, b: float, rtol: float) -> bool:
    if math.isnan(a) and math.isnan(b):
        return True
    return a == b or abs(a - b) <= rtol * max(abs(a), abs(b), 1e-12)


def _csv_diff(a: Path, b: Path, rtol: float) -> str | None:
    ra = list(csv.reader(a.open(newline="")))
    rb = list(csv.reader(b.open(newline="")))
    if ra[:1] != rb[:1]:
        return f"columns differ: {ra[:1]} vs {rb[:1]}"
    if len(ra) != len(rb):
        return f"{len(ra) - 1} rows vs {len(rb) - 1}"
    for i, (x, y) in enumerate(zip(ra[1:], rb[1:], strict=True)):
        for j, (u, v) in enumerate(zip(x, y, strict=True)):
            if u == v:
                continue
            try:
                if _close(float(u), float(v), rtol):
                    continue
            except ValueError:
                pass
            return f"row {i + 1} column {ra[0][j]!r}: {u} vs {v}"
    return None


def _npz_diff(a: Path, b: Path, rtol: float) -> str | None:
    za, zb = np.load(a, allow_pickle=False), np.load(b, allow_pickle=False)
    if sorted(za.files) != sorted(zb.files):
        return f"arrays differ: {sorted(za.files)} vs {sorted(zb.files)}"
    for k in za.files:
        x, y = za[k], zb[k]
        if x.shape != y.shape:
            return f"{k}: shape {x.shape} vs {y.shape}"
        if x.dtype.kind in "fc":
            if not np.allclose(x, y, rtol=rtol, atol=0.0, equal_nan=True):
                i = int(np.argmax(~np.isclose(x, y, rtol=rtol, atol=0.0, equal_nan=True)))
                return f"{k}: first difference at flat index {i}: {x.flat[i]!r} vs {y.flat[i]!r}"
        elif not np.array_equal(x, y):
            return f"{k}: values differ"
    return None


def compare(a: Path, b: Path, rtol: float) -> list[str]:
    problems: list[str] = []
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for missing in sorted(set(files_a) ^ set(files_b)):
        problems.append(f"{missing}: only in {'A' if missing in files_a else 'B'}")
    for rel in sorted(set(files_a) & set(files_b)):
        pa, pb = a / rel, b / rel
        diff: str | None
        if rel.name.endswith((".events.jsonl", "events.csv")):
            ea, eb = _events(pa), _events(pb)
            diff = None if ea == eb else next(
                (f"event {i}: {x} vs {y}" for i, (x, y) in enumerate(zip(ea, eb, strict=False)) if x != y),
                f"{len(ea)} events vs {len(eb)}")
        elif rel.suffix == ".csv":
            diff = _csv_diff(pa, pb, rtol)
        elif rel.suffix == ".npz":
            diff = _npz_diff(pa, pb, rtol)
        else:
            diff = None if pa.read_bytes() == pb.read_bytes() else "bytes differ"
        print(f"{'same' if diff is None else 'DIFFERENT'}: {rel}" + ("" if diff is None else f" ({diff})"))
        if diff is not None:
            problems.append(f"{rel}: {diff}")
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.behaviour_check", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="run the log replays and the scenarios, keep their outputs")
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--repo", type=Path, default=REPO, help="checkout to run (default: this one)")
    r.add_argument("--python", default=sys.executable, help="interpreter to run it with")
    r.add_argument("--data", type=Path, help="folder of <autopilot>/<log>.tlog to replay (default: "
                   "tests/data, else ../shared/data); give both recordings the same one")
    c = sub.add_parser("compare", help="compare two recordings")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--rtol", type=float, default=0.0, help="relative tolerance on numbers (0: exact)")
    args = p.parse_args(argv)
    if args.cmd == "record":
        record(args.out, args.repo.resolve(), args.python, args.data)
        return 0
    problems = compare(args.a, args.b, args.rtol)
    print(f"{len(problems)} difference(s)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
