#!/usr/bin/env python3
"""Regenerates the deterministic tables of the READMEs from the current code, or checks them.

A table that a command makes sits in a Markdown file between two markers:

    <!-- figure NAME: BINARY ARGS... -->
    | the table | ... |
    <!-- /figure -->

The command runs with `OUT` in its arguments replaced by a scratch folder and must write
`OUT/table.md`; the table lines of that file (those starting with `|`) replace the block,
and the whole file is kept as `docs/figures/NAME.md`. With `--check` nothing is written:
any difference is printed and the exit status is 1 (a stale figure). Plots a command
writes (`OUT/*.png`) are copied to `docs/figures/NAME*.png` when regenerating; they are not
compared (their pixels depend on the font rasteriser, the tables do not).

Only simulated, seeded runs belong here: they repeat bit for bit on any machine.
"""

import argparse
import difflib
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FILES = ["README.md", "targets/processes/sim/README.md"]
BLOCK = re.compile(
    r"(<!-- figure (?P<name>[a-z0-9_-]+): (?P<command>[^\n]*?) -->\n)(?P<body>.*?)(<!-- /figure -->)",
    re.S,
)


def run_block(name, command, bin_dir, scratch):
    out = os.path.join(scratch, name)
    os.makedirs(out, exist_ok=True)
    argv = [a.replace("OUT", out) for a in shlex.split(command)]
    argv[0] = os.path.join(bin_dir, argv[0])
    if not os.path.exists(argv[0]):
        sys.exit(f"figures: {argv[0]} not found (build it first, e.g. cargo build -p crossvs-sim)")
    done = subprocess.run(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if done.returncode != 0:
        sys.exit(f"figures: `{command}` failed ({done.returncode}):\n{done.stderr}")
    table_md = os.path.join(out, "table.md")
    with open(table_md) as f:
        full = f.read()
    table = "".join(line for line in full.splitlines(keepends=True) if line.startswith("|"))
    return out, full, table


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="compare, write nothing, exit 1 when stale")
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "target", "debug"),
                    help="where the binaries are (results do not depend on the build profile)")
    args = ap.parse_args()
    stale = []
    count = 0
    with tempfile.TemporaryDirectory(prefix="crossvs-figures-") as scratch:
        for rel in FILES:
            path = os.path.join(ROOT, rel)
            if not os.path.exists(path):
                continue
            with open(path) as f:
                text = f.read()
            pieces = []
            last = 0
            for m in BLOCK.finditer(text):
                name, command, body = m.group("name"), m.group("command"), m.group("body")
                out, full, table = run_block(name, command, args.bin_dir, scratch)
                count += 1
                print(f"{rel}: {name}: {command}")
                if table != body:
                    stale.append(f"{rel}: {name}")
                    sys.stdout.writelines(difflib.unified_diff(
                        body.splitlines(keepends=True), table.splitlines(keepends=True),
                        f"{rel} ({name}, as written)", f"{name} (the code now)"))
                kept = os.path.join(ROOT, "docs", "figures", f"{name}.md")
                old_full = open(kept).read() if os.path.exists(kept) else None
                if old_full != full:
                    stale.append(f"docs/figures/{name}.md")
                if not args.check:
                    with open(kept, "w") as f:
                        f.write(full)
                    for png in sorted(p for p in os.listdir(out) if p.endswith(".png")):
                        stem = os.path.splitext(png)[0]
                        target = f"{name}.png" if stem in ("sweep", name) else f"{name}_{stem}.png"
                        shutil.copyfile(os.path.join(out, png), os.path.join(ROOT, "docs", "figures", target))
                pieces.append(text[last:m.start("body")])
                pieces.append(table)
                last = m.end("body")
            pieces.append(text[last:])
            if not args.check:
                with open(path, "w") as f:
                    f.write("".join(pieces))
    if count == 0:
        sys.exit("figures: no figure block found")
    if stale:
        what = "stale" if args.check else "regenerated"
        print(f"figures: {len(stale)} {what}: " + ", ".join(stale))
        if args.check:
            print("figures: run ./scripts/figures.sh and commit the result")
            sys.exit(1)
    print(f"figures: {count} tables {'checked' if args.check else 'written'}, "
          f"{'all current' if not stale else 'updated'}")


if __name__ == "__main__":
    main()
