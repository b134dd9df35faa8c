#!/usr/bin/env python3
"""Checks that CPU training resumes bit for bit and that data-loading worker processes
give the very batches the single data thread gives.

    python check_resume.py [--data DATA]     # default: a make_fake_dataset.py set in a temp dir

Three tiny CPU runs of the same recipe (1 stack x 8 features, 64x64 input, batch 4):
8 iterations straight; 3 iterations, stopped, then resumed for 5 from the checkpoint;
8 iterations straight with 2 worker processes. Every weight and every Adam moment of the
three final checkpoints must be equal, bit for bit. Exit status 1 if not.
"""

import argparse
import os
import subprocess
import sys
import tempfile

import torch

import train

HERE = os.path.dirname(os.path.abspath(__file__))
TINY = ["--stacks", "1", "--features", "8", "--stem", "8", "--input-size", "64", "--batch", "4",
        "--iterations", "8", "--warmup", "2", "--val-every", "1000", "--val-count", "4",
        "--ckpt-every", "1000", "--log-every", "4", "--threads", "1", "--device", "cpu"]


def tensors(state):
    """Every tensor of a checkpoint (weights and optimiser moments) by a stable name."""
    out = {f"model.{k}": v for k, v in state["model"].items()}
    for pid, st in state["optimizer"]["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                out[f"opt.{pid}.{k}"] = v
    return out


def differences(a, b):
    """Names of the tensors of checkpoints a and b that are not bit for bit equal."""
    ta, tb = tensors(a), tensors(b)
    if ta.keys() != tb.keys():
        return sorted(set(ta) ^ set(tb))
    return [k for k in ta if not torch.equal(ta[k], tb[k])]


def run(data, ckpt, *extra):
    """One train.py session in its own process (torch's thread settings are per process);
    its final checkpoint."""
    subprocess.run([sys.executable, os.path.join(HERE, "train.py"), "--data", data, "--ckpt-dir", ckpt,
                    *TINY, *extra], check=True, stdout=subprocess.DEVNULL)
    return train.load_checkpoint(os.path.join(ckpt, "latest.pt"))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = a.data
        if data is None:
            data = os.path.join(tmp, "data")
            subprocess.run([sys.executable, os.path.join(HERE, "make_fake_dataset.py"), data,
                            "--train", "16", "--val", "4", "--test", "4"], check=True)
        straight = run(data, os.path.join(tmp, "straight"), "--workers", "0")
        run(data, os.path.join(tmp, "resumed"), "--workers", "0", "--stop-after", "3")
        resumed = run(data, os.path.join(tmp, "resumed"), "--workers", "0", "--resume")
        workers = run(data, os.path.join(tmp, "workers"), "--workers", "2")
    failed = False
    for name, other in (("3 + resume 5", resumed), ("2 worker processes", workers)):
        if other["iteration"] != straight["iteration"]:
            print(f"{name}: ended at iteration {other['iteration']}, not {straight['iteration']}")
            failed = True
            continue
        diff = differences(straight, other)
        n = len(tensors(straight))
        print(f"{name} vs 8 straight: {n - len(diff)} of {n} tensors bit for bit equal"
              + (f"; differ: {diff[:5]}" if diff else ""))
        failed |= bool(diff)
    print("FAIL" if failed else "OK: CPU resume and worker loading are bit-exact")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
