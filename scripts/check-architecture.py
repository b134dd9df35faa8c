#!/usr/bin/env python3
"""Checks that the workspace is the house ARCHITECTURE.md describes.

1. The crate table of ARCHITECTURE.md (the rows between `<!-- crates -->` and
   `<!-- /crates -->`: crate, path, layer, may depend on) lists exactly the workspace's
   crates at their paths (`cargo metadata`).
2. Each crate depends (normal, build and dev dependencies) only on the workspace crates its
   row allows: a new edge that breaks a layer fails here until the table says why it is
   allowed.
3. The flight binary (crossvs-servo) and the perception process (perception_proc with its
   runtime) pull in no simulator, renderer or plotting crate (`cargo tree`).
4. No module of a crate imports a module that imports it back (an import circle between
   the top-level modules of a crate's `src/`).
5. No source file is longer than 800 lines before its tests (`#[cfg(test)]`).

Exit status 1 with every finding printed; 0 when the house is in order.
"""

import json
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAX_LINES = 800
# What the flight binary and the perception process must never contain.
NOT_IN_FLIGHT = {"crossvs-world", "crossvs-render", "crossvs-experiment", "crossvs-sim",
                 "crossvs-plot", "plotters", "crossvs-timing", "crossvs-tests"}
FLIGHT_PROCESSES = [("crossvs-servo", []), ("perception_proc", ["--features", "runtime"])]


def table_rows():
    with open(os.path.join(ROOT, "ARCHITECTURE.md")) as f:
        text = f.read()
    m = re.search(r"<!-- crates -->\n(.*?)<!-- /crates -->", text, re.S)
    if not m:
        sys.exit("check-architecture: ARCHITECTURE.md has no <!-- crates --> table")
    rows = {}
    for line in m.group(1).splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 4 or cells[0] in ("crate", "") or set(cells[0]) <= {"-", ":"}:
            continue
        name = cells[0].strip("`")
        path = cells[1].strip("`")
        allowed = {a.strip().strip("`") for a in cells[3].split(",") if a.strip() not in ("", "-", "nothing")}
        rows[name] = (path, cells[2], allowed)
    return rows


def metadata():
    out = subprocess.run(["cargo", "metadata", "--format-version", "1", "--no-deps"],
                         cwd=ROOT, check=True, capture_output=True, text=True).stdout
    return json.loads(out)["packages"]


def import_cycles(src_dir):
    """Pairs of a crate's top-level modules that import each other (via `crate::m`)."""
    modules = {}
    for entry in sorted(os.listdir(src_dir)):
        full = os.path.join(src_dir, entry)
        if entry.endswith(".rs") and entry not in ("lib.rs", "main.rs"):
            modules[entry[:-3]] = [full]
        elif os.path.isdir(full) and os.path.exists(os.path.join(full, "mod.rs")):
            files = []
            for d, _, fs in os.walk(full):
                files += [os.path.join(d, f) for f in fs if f.endswith(".rs")]
            modules[entry] = files
    uses = {}
    for m, files in modules.items():
        text = ""
        for path in files:
            with open(path) as f:
                body = f.read()
            # the tests of a module may reach anywhere; comments and docs import nothing
            code = body.split("#[cfg(test)]", 1)[0]
            text += "\n".join(l for l in code.splitlines() if not l.lstrip().startswith("//"))
        uses[m] = {u for u in re.findall(r"crate::([a-z_0-9]+)", text) if u in modules and u != m}
    found = []
    for a in sorted(uses):
        for b in sorted(uses[a]):
            if a < b and a in uses.get(b, ()):
                found.append((a, b))
    return found


def long_files():
    tracked = subprocess.run(["git", "ls-files", "*.rs"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.split()
    others = subprocess.run(["git", "ls-files", "--others", "--exclude-standard", "*.rs"],
                            cwd=ROOT, check=True, capture_output=True, text=True).stdout.split()
    found = []
    for rel in tracked + others:
        if "/tests/" in rel or rel.startswith("tests/tests/") or not os.path.exists(os.path.join(ROOT, rel)):
            continue
        with open(os.path.join(ROOT, rel)) as f:
            lines = f.read().split("\n#[cfg(test)]", 1)[0].count("\n") + 1
        if lines > MAX_LINES:
            found.append((rel, lines))
    return found


def main():
    problems = []
    rows = table_rows()
    packages = metadata()
    names = {p["name"] for p in packages}
    for p in packages:
        name = p["name"]
        path = os.path.relpath(os.path.dirname(p["manifest_path"]), ROOT)
        if name not in rows:
            problems.append(f"{name} ({path}) is not in ARCHITECTURE.md's crate table")
            continue
        want_path, _, allowed = rows[name]
        if want_path != path:
            problems.append(f"{name}: ARCHITECTURE.md says {want_path}, it is at {path}")
        deps = {d["name"] for d in p["dependencies"] if d["name"] in names}
        for d in sorted(deps - allowed):
            problems.append(f"{name} depends on {d}, which its layer may not (ARCHITECTURE.md)")
        for d in sorted(allowed - deps - {"*"}):
            if d not in names:
                problems.append(f"{name}: ARCHITECTURE.md allows {d}, which is no crate")
        src = os.path.join(os.path.dirname(p["manifest_path"]), "src")
        if os.path.isdir(src):
            for a, b in import_cycles(src):
                problems.append(f"{name}: modules {a} and {b} import each other")
    for name in sorted(set(rows) - names):
        problems.append(f"ARCHITECTURE.md lists {name}, which is no workspace crate")
    for crate, extra in FLIGHT_PROCESSES:
        tree = subprocess.run(["cargo", "tree", "-p", crate, *extra, "-e", "normal,build",
                               "--prefix", "none", "--format", "{p}"],
                              cwd=ROOT, check=True, capture_output=True, text=True).stdout
        pulled = {line.split()[0] for line in tree.splitlines() if line.strip()}
        for bad in sorted(pulled & NOT_IN_FLIGHT):
            problems.append(f"{crate} pulls in {bad}")
    for rel, n in long_files():
        problems.append(f"{rel}: {n} lines before its tests (at most {MAX_LINES})")
    for p in problems:
        print(f"check-architecture: {p}")
    if problems:
        return 1
    print(f"check-architecture: ok ({len(packages)} crates, their layers, no import circle, "
          f"no file over {MAX_LINES} lines, the flight processes free of the simulator)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
