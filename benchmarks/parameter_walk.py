"""The walk of a parameter from a recording through fit to simulate (issue 22, target A).

    python benchmarks/parameter_walk.py [--recording FILE] [--free NAMES] [--tree DIR] [--list]

In one process, under a ``sys.setprofile`` tracer (Python 3.11; ``threading.setprofile``
too, for threads the commands start):

1. ``pendulum_twin.cli.main(["-q", "fit", REC, "--out", TMP.toml, "--no-progress"])`` on a
   small fixture recording (default ``tests/fixtures/rig/swing_90deg_b.csv``), then
2. ``pendulum_twin.cli.main(["simulate", "--params", TMP.toml, "--duration", "1",
   "--out", TMP.csv])``.

For every Python call whose code object's file is inside the tree's
``src/pendulum_twin`` the tracer records the module (``pendulum_twin.x.y``).  Calls into
numba-compiled functions are C calls and do not appear.  It reports:

* rooms: the distinct package modules entered (a function of them called; a module body
  run by an import is counted apart, as "imported", and is not a room);
* packages: the distinct top-level packages and modules entered (``physics``, ``cli``, ...;
  the package root ``pendulum_twin/__init__.py`` is ``__init__``);
* climbs back up: call edges from a module of a LOWER layer (a smaller number in the
  layer table of ``docs/architecture.md``, which sits nearer the foundation) to one of a
  HIGHER layer (a larger number).  The caller is the nearest package frame below the
  callee on the stack, so a callback passed down (through scipy's ``least_squares``, say)
  and called from below counts; such edges are marked "via <the foreign module>".  Counted
  as distinct (caller module, callee module) pairs and as total calls.  Not counted: the
  calls the import machinery itself makes into the package (the root's meta-path finder
  ``find_spec``, run for every import anywhere while the package is loaded; a package's
  PEP 562 ``__getattr__`` probed by ``from pendulum_twin import x``): the frame right
  below the callee is importlib's; they are counted apart.  Calls within one
  module are not edges; calls within one layer row are not climbs (listed apart when the
  row's order is climbed: a row lists its peers in their import order);
* the modules that open the parameter file for reading (an ``open`` audit event on the
  path, attributed to the nearest package frame), and those that open the recording;
* the modules that touch the ``Params`` object: a function of them called with a
  ``physics.params.Params`` among its arguments, or calling a method of ``Params``
  (attribute reads such as ``p.pendulum.length`` are not calls and are not seen).

The layer table is read with the parser of ``tests/test_layout.py`` (the first markdown
table under the first heading: layer number, the names in backticks of its second
column).  Names the table does not list (the table before issue 22 did not list the
package root, ``__main__``, ``_lazy``, ``_numba_cache``, ``progress``) get the row issue 22
gave them (``FALLBACK``), and the report says which did.

The tree is this file's own (``Path(__file__).parents[1]``), or ``--tree DIR``; its
``src`` is put first on ``sys.path`` and the script checks the package it imported comes
from there.  Exit status 0 when both commands succeeded.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

#: unlisted name -> the listed name whose row it takes (the rows issue 22 gave them).
FALLBACK = {"__init__": "cli", "__main__": "cli", "_lazy": "errors", "_numba_cache": "errors",
            "progress": "errors", "_version": "errors", "checks": "errors", "inputs": "errors"}


def layer_table(text: str) -> list[tuple[int, list[str]]]:
    """The rows of a layer table (tests/test_layout.py's reader, loaded from this script's
    own checkout, so that the same parser reads the table of any ``--tree``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "_layout_reader", Path(__file__).resolve().parents[1] / "tests" / "test_layout.py")
    reader = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reader)
    return reader.layer_table(text)


def top(module: str) -> str:
    """pendulum_twin.x.y -> x; the root -> __init__."""
    return module.split(".")[1] if module.count(".") else "__init__"


class Walk:
    """The tracer and what it saw."""

    def __init__(self, pkg_dir: Path):
        self.pkg_dir = str(pkg_dir) + os.sep
        self.src_dir = pkg_dir.parent
        self._mods: dict[str, str | None] = {}
        self.phase = "-"
        self.entered: dict[str, set[str]] = collections.defaultdict(set)   # phase -> modules
        self.imported: dict[str, set[str]] = collections.defaultdict(set)
        self.edges: collections.Counter = collections.Counter()             # (caller, callee, how)
        self.detail = collections.defaultdict(collections.Counter)          # pair -> (fn, fn, how)
        self.calls = 0
        self.params_cls = None
        self.touch_params: set[str] = set()
        self.watch: dict[str, str] = {}                                     # path -> label
        self.opened: dict[str, set[str]] = collections.defaultdict(set)     # label -> modules

    def module_of(self, filename: str) -> str | None:
        try:
            return self._mods[filename]
        except KeyError:
            pass
        mod = None
        if filename.startswith(self.pkg_dir) and filename.endswith(".py"):
            parts = Path(filename).relative_to(self.src_dir).with_suffix("").parts
            mod = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        self._mods[filename] = mod
        return mod

    def _caller(self, frame, detail=False):
        """(nearest package module below ``frame``, how it called: "direct", "import" when
        the import machinery made the call (a meta-path finder's ``find_spec``, a package's
        ``__getattr__`` asked by ``from . import x``), else "via <the foreign module that made the call>");
        with ``detail`` also the caller's function name."""
        f, between = frame.f_back, []
        while f is not None:
            m = self.module_of(f.f_code.co_filename)
            if m is not None:
                if not between:
                    how = "direct"
                elif between[0].startswith(("importlib", "_frozen_importlib")):
                    how = "import"
                else:
                    how = "via " + between[0]
                return (m, how, f.f_code.co_qualname) if detail else (m, how)
            between.append(f.f_globals.get("__name__") or "?")
            f = f.f_back
        return (None, "direct", None) if detail else (None, "direct")

    def profile(self, frame, event, arg):
        if event != "call":
            return
        code = frame.f_code
        mod = self.module_of(code.co_filename)
        if mod is None:
            return
        if code.co_name == "<module>":
            self.imported[self.phase].add(mod)
            return
        self.calls += 1
        self.entered[self.phase].add(mod)
        caller, how, fn = self._caller(frame, detail=True)
        if caller is not None and caller != mod:
            self.edges[(caller, mod, how)] += 1
            self.detail[(caller, mod)][(fn, code.co_qualname, how)] += 1
        if self.params_cls is None:
            pm = sys.modules.get("pendulum_twin.physics.params")
            self.params_cls = getattr(pm, "Params", None) if pm is not None else None
        if self.params_cls is not None:
            n = code.co_argcount + code.co_kwonlyargcount
            if n:
                loc = frame.f_locals
                for name in code.co_varnames[:n]:
                    if isinstance(loc.get(name), self.params_cls):
                        self.touch_params.add(mod)
                        if name == "self" and caller is not None:  # a method of Params
                            self.touch_params.add(caller)
                        break

    def audit(self, event, args):
        if event != "open" or not self.watch:
            return
        path, mode, flags = (tuple(args) + (None, None, None))[:3]
        if not isinstance(path, (str, bytes, os.PathLike)):
            return
        try:
            key = os.path.realpath(os.fsdecode(path))
        except (TypeError, ValueError):
            return
        label = self.watch.get(key)
        if label is None:
            return
        if isinstance(mode, str):
            if any(c in mode for c in "wax+"):
                return
        elif isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR):
            return
        mod, _ = self._caller(sys._getframe(0))
        self.opened[label].add(mod or "(outside the package)")

    def start(self):
        threading.setprofile(self.profile)
        sys.setprofile(self.profile)

    def stop(self):
        sys.setprofile(None)
        threading.setprofile(None)


def run_cli(main, argv: list[str]) -> tuple[int, str, float]:
    buf = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return int(code or 0), buf.getvalue(), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", type=Path, default=Path(__file__).resolve().parents[1],
                    help="the checkout to walk (default: this file's, %(default)s)")
    ap.add_argument("--recording", default="tests/fixtures/rig/swing_90deg_b.csv",
                    help="the recording to fit, relative to the tree (default %(default)s)")
    ap.add_argument("--free", default=None, help="passed to fit --free (default: the fit's own set)")
    ap.add_argument("--list", action="store_true", help="list the rooms and every cross-module edge")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this file")
    args = ap.parse_args(argv)
    tree = args.tree.resolve()
    src, pkg = tree / "src", tree / "src" / "pendulum_twin"
    rows = layer_table((tree / "docs" / "architecture.md").read_text())
    rank = {name: (layer, pos) for layer, names in rows for pos, name in enumerate(names)}
    fell_back = set()

    def rank_of(module: str):
        t = top(module)
        if t in rank:
            return rank[t]
        fell_back.add(t)
        return rank[FALLBACK[t]] if FALLBACK.get(t) in rank else (None, None)

    sys.path.insert(0, str(src))
    walk = Walk(pkg)
    rec = (tree / args.recording).resolve()
    sys.addaudithook(walk.audit)
    status = {}
    with tempfile.TemporaryDirectory() as tmp:
        toml, csv = Path(tmp) / "walk.toml", Path(tmp) / "walk.csv"
        walk.watch = {os.path.realpath(toml): "parameter file", os.path.realpath(rec): "recording"}
        fit_argv = ["-q", "fit", str(rec), "--out", str(toml), "--no-progress"]
        if args.free:
            fit_argv += ["--free", args.free]
        sim_argv = ["simulate", "--params", str(toml), "--duration", "1", "--out", str(csv)]
        walk.start()
        try:
            walk.phase = "import"
            from pendulum_twin import cli  # the imports are part of the walk
            walk.phase = "fit"
            status["fit"] = run_cli(cli.main, fit_argv)
            walk.phase = "simulate"
            status["simulate"] = (run_cli(cli.main, sim_argv) if toml.exists()
                                  else (99, "no parameter file: fit wrote none", 0.0))
        finally:
            walk.stop()
    import pendulum_twin
    if not Path(pendulum_twin.__file__).resolve().is_relative_to(pkg):
        print(f"imported {pendulum_twin.__file__}, not the tree's {pkg}", file=sys.stderr)
        return 2
    ok = True
    for name, (code, text, secs) in status.items():
        print(f"{name}: exit {code}, {secs:.1f} s under the tracer")
        if code != 0:
            ok = False
            print(text[-3000:], file=sys.stderr)

    rooms = set().union(*walk.entered.values())
    imported = set().union(*walk.imported.values())
    packages = {top(m) for m in rooms}
    climbs = collections.Counter()        # (caller, callee) -> calls, the code's own calls
    climb_how = collections.defaultdict(set)
    probes = collections.Counter()        # the import machinery's __getattr__ probes upward
    in_row = collections.Counter()
    pairs = collections.Counter()
    for (a, b, how), n in walk.edges.items():
        (la, pa), (lb, pb) = rank_of(a), rank_of(b)
        if how == "import":
            if la is not None and lb is not None and la < lb:
                probes[(a, b)] += n
            continue
        pairs[(a, b)] += n
        if la is None or lb is None:
            continue
        if la < lb:
            climbs[(a, b)] += n
            climb_how[(a, b)].add(how)
        elif la == lb and top(a) != top(b) and pa < pb:
            in_row[(a, b)] += n

    def fns(a, b, skip_import=True):
        c = collections.Counter()
        for (f, g, how), n in walk.detail[(a, b)].items():
            if (how == "import") != skip_import:
                c[f"{f} -> {g} ({how})"] += n
        return "; ".join(f"{k}: {n}" for k, n in c.most_common(4)) + (" ..." if len(c) > 4 else "")

    print(f"\ntree {tree} ({rec.name}; fit --free {args.free or '(default)'}; simulate --duration 1)")
    print(f"Python calls into the package seen: {walk.calls}")
    print(f"rooms (distinct modules entered): {len(rooms)}"
          + "".join(f"; {ph} {len(ms)}" for ph, ms in walk.entered.items() if ms))
    print(f"modules imported (bodies run): {len(imported)}")
    print(f"packages (distinct top-level packages/modules entered): {len(packages)}: {', '.join(sorted(packages))}")
    print(f"cross-module call edges: {len(pairs)} distinct pairs, {sum(pairs.values())} calls")
    n_via = sum(1 for k in climbs if any(h != "direct" for h in climb_how[k]))
    print(f"climbs back up (lower layer -> higher layer): {len(climbs)} distinct pairs, "
          f"{sum(climbs.values())} calls ({n_via} pair(s) through foreign frames: callbacks)")
    for (a, b), n in sorted(climbs.items(), key=lambda kv: (-kv[1], kv[0])):
        print(f"    {a} (layer {rank_of(a)[0]}) -> {b} (layer {rank_of(b)[0]}): {n} call(s)  [{fns(a, b)}]")
    if probes:
        print(f"not counted: calls the import machinery made upward into the package (find_spec, "
              f"__getattr__) while a lower module imported: {len(probes)} pair(s), {sum(probes.values())} calls")
        if args.list:
            for (a, b), n in sorted(probes.items(), key=lambda kv: (-kv[1], kv[0])):
                print(f"    {a} -> {b}: {n}  [{fns(a, b, skip_import=False)}]")
    if in_row:
        print(f"within a layer row against its order (not climbs): {len(in_row)} pair(s), {sum(in_row.values())} calls")
        for (a, b), n in sorted(in_row.items()):
            print(f"    {a} -> {b}: {n}  [{fns(a, b)}]")
    for label in ("recording", "parameter file"):
        ms = sorted(walk.opened.get(label, ()))
        print(f"modules that open the {label} for reading: {len(ms)}: {', '.join(ms)}")
    print(f"modules that touch Params (called with one, or calling its methods): {len(walk.touch_params)}: "
          f"{', '.join(sorted(walk.touch_params))}")
    if fell_back:
        print("not in this tree's layer table, given issue 22's row: "
              + ", ".join(f"{t} (as {FALLBACK.get(t, '?')}, layer {rank_of('pendulum_twin.' + t)[0]})"
                          for t in sorted(fell_back)))
    if args.list:
        print("\nrooms:")
        for m in sorted(rooms):
            print(f"    {m} (layer {rank_of(m)[0]})")
        print("cross-module edges (caller -> callee: calls):")
        for (a, b), n in sorted(pairs.items()):
            print(f"    {a} -> {b}: {n}")
    if args.json:
        args.json.write_text(json.dumps({
            "tree": str(tree), "rooms": sorted(rooms), "packages": sorted(packages),
            "imported": sorted(imported),
            "climbs": [[a, b, n, sorted(climb_how[(a, b)])] for (a, b), n in sorted(climbs.items())],
            "probes": [[a, b, n] for (a, b), n in sorted(probes.items())],
            "edges": [[a, b, n] for (a, b), n in sorted(pairs.items())],
            "opened": {k: sorted(v) for k, v in walk.opened.items()},
            "touch_params": sorted(walk.touch_params),
            "status": {k: v[0] for k, v in status.items()}}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
