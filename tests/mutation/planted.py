"""Planted-bug (mutation) check: ``make mutation`` or ``python tests/mutation/planted.py``.

Each entry of ``mutants.toml`` plants one small bug (an exact snippet of a source file
replaced by another) in the modules that decide safety and results. For each one this
script copies the tree to a scratch folder, plants the bug, runs the tests the entry
names with a fresh numba cache (so compiled kernels are rebuilt from the mutated
source), and records whether a test failed (the mutant is *killed*) or all passed (it
*survived*). A mutant whose snippet is no longer in the source is an error, so the list
cannot silently go stale. The tree is checked unmutated first: its tests must pass.

Why a curated list and not a mutation tool: cosmic-ray finds 8,583 mutants in the ten
safety modules, and each costs a test run with numba recompiling the kernels (docs/
testing.md has the figures): days of CPU on a 2-core machine. The list holds the bugs
that matter, one or more per rule, written as a reviewer would plant them.

Writes ``<out>/mutation.md`` (a table: mutant, module, verdict, first failing test) and
``<out>/mutation.json``, and prints the kill rate per module and overall. Exit status 0
when the overall rate meets ``--target`` (default 90 %), 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MUTANTS = Path(__file__).with_name("mutants.toml")
#: What a scratch copy of the tree needs to run the tests.
COPIED = ("src", "tests", "benchmarks", "pyproject.toml")


@dataclass(frozen=True)
class Mutant:
    """One planted bug.

    Attributes:
        id: Short name.
        module: The rule or module it attacks (rows of the summary).
        file: Source file, relative to the repository root.
        find: Exact text, present exactly once in ``file``.
        replace: What it becomes.
        tests: Test files or node ids (relative to the root) that should catch it.
        why: What the bug means, in a sentence.
    """

    id: str
    module: str
    file: str
    find: str
    replace: str
    tests: tuple[str, ...]
    why: str = ""


def load_mutants(path: Path = MUTANTS) -> list[Mutant]:
    """Read and check the list: unique ids, every snippet present exactly once."""
    raw = tomllib.loads(path.read_text())["mutant"]
    out = []
    for r in raw:
        m = Mutant(
            r["id"], r["module"], r["file"], r["find"], r["replace"], tuple(r["tests"]), r.get("why", "")
        )
        text = (ROOT / m.file).read_text()
        n = text.count(m.find)
        if n != 1:
            raise SystemExit(f"mutant {m.id!r}: its snippet occurs {n} times in {m.file} (expected once)")
        if m.find == m.replace:
            raise SystemExit(f"mutant {m.id!r}: find and replace are the same")
        out.append(m)
    ids = [m.id for m in out]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise SystemExit(f"duplicate mutant ids: {sorted(dup)}")
    return out


def make_copy(dest: Path) -> Path:
    """A scratch copy of what the tests need (compiled extension included)."""
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(
                src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")
            )
        else:
            shutil.copy2(src, dest / name)
    return dest


def run_tests(copy: Path, tests: tuple[str, ...], timeout: float) -> tuple[bool, str, float]:
    """Run ``tests`` in ``copy`` with a fresh numba cache: (passed, first failure, seconds)."""
    with tempfile.TemporaryDirectory(prefix="numba-") as cache:
        env = dict(
            os.environ, PYTHONPATH=str(copy / "src"), NUMBA_CACHE_DIR=cache, PYTHONDONTWRITEBYTECODE="1"
        )
        argv = [sys.executable, "-m", "pytest", "-x", "-q", "-rfE", "-p", "no:cacheprovider"]
        t0 = time.perf_counter()
        try:
            r = subprocess.run(
                [*argv, *tests], cwd=copy, env=env, capture_output=True, text=True, timeout=timeout
            )
        except subprocess.TimeoutExpired:
            return False, f"timed out after {timeout:.0f} s", time.perf_counter() - t0
        wall = time.perf_counter() - t0
    if r.returncode == 0:
        return True, "", wall
    lines = r.stdout.strip().splitlines()
    failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))] or lines[-1:] or ["?"]
    return False, failed[0].removeprefix("FAILED ").split(" - ")[0], wall


def plant(copy: Path, m: Mutant) -> str:
    """Plant ``m`` in ``copy``; return the original text to restore."""
    p = copy / m.file
    original = p.read_text()
    p.write_text(original.replace(m.find, m.replace, 1))
    return original


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "mutation", help="report folder")
    ap.add_argument("--only", default="", help="comma list of mutant ids or modules to run")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="mutants run at once")
    ap.add_argument("--timeout", type=float, default=900.0, help="per mutant [s]; a timeout counts as killed")
    ap.add_argument("--target", type=float, default=90.0, help="overall kill rate [%%] for exit status 0")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    args = ap.parse_args()
    mutants = load_mutants()
    if args.only:
        keep = {s.strip() for s in args.only.split(",")}
        mutants = [m for m in mutants if m.id in keep or m.module in keep]
    if args.list:
        for m in mutants:
            print(f"{m.id:<28} {m.module:<16} {m.file}: {m.why}")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mutation-") as tmp:
        copies = [make_copy(Path(tmp) / f"w{i}") for i in range(max(1, args.jobs))]
        tests = tuple(dict.fromkeys(t for m in mutants for t in m.tests))
        ok, failure, wall = run_tests(copies[0], tests, args.timeout)
        if not ok:
            print(f"the unmutated tree fails its own tests ({failure}); fix that first", file=sys.stderr)
            return 2
        print(f"unmutated tree: {len(tests)} test files pass ({wall:.0f} s)", flush=True)
        free = list(copies)
        results: dict[str, dict[str, object]] = {}

        def one(m: Mutant) -> None:
            copy = free.pop()
            try:
                original = plant(copy, m)
                try:
                    passed, failure, wall = run_tests(copy, m.tests, args.timeout)
                finally:
                    (copy / m.file).write_text(original)
            finally:
                free.append(copy)
            verdict = "survived" if passed else "killed"
            results[m.id] = {"module": m.module, "verdict": verdict, "by": failure, "seconds": round(wall, 1)}
            print(f"{m.id:<28} {verdict:<8} {wall:6.0f} s  {failure}", flush=True)

        with ThreadPoolExecutor(max_workers=len(copies)) as pool:
            list(pool.map(one, mutants))
    return report(mutants, results, args.out, args.target)


def report(mutants: list[Mutant], results: dict[str, dict[str, object]], out: Path, target: float) -> int:
    """Write mutation.md / mutation.json, print the rates; the exit status."""
    modules = list(dict.fromkeys(m.module for m in mutants))
    lines = ["# Planted-bug check", "", "| module | mutants | killed | rate |", "|---|---|---|---|"]
    for mod in modules:
        rs = [results[m.id] for m in mutants if m.module == mod]
        k = sum(r["verdict"] == "killed" for r in rs)
        lines.append(f"| {mod} | {len(rs)} | {k} | {100 * k / len(rs):.0f} % |")
    killed = sum(r["verdict"] == "killed" for r in results.values())
    rate = 100.0 * killed / max(1, len(results))
    lines += ["", f"Overall: {killed} of {len(results)} killed ({rate:.1f} %).", ""]
    lines += ["| mutant | module | bug | verdict | first failing test |", "|---|---|---|---|---|"]
    for m in mutants:
        r = results[m.id]
        lines.append(f"| {m.id} | {m.module} | {m.why} | {r['verdict']} | {str(r['by']).replace('|', '/')} |")
    (out / "mutation.md").write_text("\n".join(lines) + "\n")
    (out / "mutation.json").write_text(json.dumps(results, indent=2) + "\n")
    print("\n".join(lines[: len(modules) + 6]))
    survivors = [m.id for m in mutants if results[m.id]["verdict"] == "survived"]
    if survivors:
        print("survived: " + ", ".join(survivors))
    print(f"report: {out / 'mutation.md'}")
    return 0 if rate >= target else 1


if __name__ == "__main__":
    sys.exit(main())
