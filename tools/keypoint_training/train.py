#!/usr/bin/env python3
"""Trains the car keypoint hourglass on a `crossvs.keypoint_dataset.v1` (or COCO-keypoints)
folder, on the CPU.

    python train.py --data DATA --ckpt-dir CKPT [--iterations 30000] [--threads 2]
    python train.py --data DATA --ckpt-dir CKPT --resume          # latest checkpoint there

Each sample: one car annotation; its box jittered (scale, shift) or, with a small
probability, the whole frame letterboxed (the perception process's crop without a
detector box); the crop warped exactly as crossvs-perception does (crop.py); colour
jitter, noise and blur on the crop's image part; horizontal flip with the L_/R_ keypoints
swapped; Gaussian targets at sub-cell positions, zero for occluded and outside keypoints
(targets.py). Adam, MSE per stack summed, cosine learning rate after a linear warm-up,
channels_last.

Every sample's augmentation comes from a generator seeded by (seed, global sample index)
and the sample order from per-epoch permutations seeded by (seed, epoch), so a run resumed
from a checkpoint (model, optimiser, iteration, RNG state) continues bit for bit.
"""

import argparse
import concurrent.futures
import glob
import json
import math
import os
import sys
import time

import numpy as np

# OpenMP threads that spin while waiting lose 3-4x on a machine whose cores are shared
# (measured here: 1.7 vs 5-6 images/s at load 5 on 2 cores); set before torch loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import torch  # noqa: E402

import crop as cropmod
import dataset as ds
import metrics
import targets as tg
from model import StackedHourglass, count_macs, count_parameters

DEFAULT_MEAN = (0.485, 0.456, 0.406)
DEFAULT_STD = (0.229, 0.224, 0.225)


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset folder (manifest.json, <split>/annotations.json)")
    ap.add_argument("--ckpt-dir", required=True)
    ap.add_argument("--resume", nargs="?", const="latest", default=None,
                    help="checkpoint file, or the latest in --ckpt-dir when given alone")
    ap.add_argument("--init", default=None,
                    help="start from this checkpoint's weights (fine-tuning, e.g. on real photos); "
                         "the architecture must match")
    ap.add_argument("--iterations", type=int, default=30000)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--lr-min", type=float, default=1e-5)
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--stacks", type=int, default=2)
    ap.add_argument("--features", type=int, default=32)
    ap.add_argument("--stem", type=int, default=16)
    ap.add_argument("--input-size", type=int, default=256)
    ap.add_argument("--sigma", type=float, default=tg.DEFAULT_SIGMA)
    ap.add_argument("--fg-weight", type=float, default=0.0,
                    help="extra loss weight near keypoints in the image, seen or not (targets.loss_weights)")
    ap.add_argument("--crop-margin", type=float, default=cropmod.DEFAULT_CROP_MARGIN)
    ap.add_argument("--letterbox-frac", type=float, default=0.1,
                    help="share of samples cropped as the whole frame (no box)")
    ap.add_argument("--flip", type=float, default=0.5)
    ap.add_argument("--box-scale", type=float, nargs=2, default=(0.75, 1.25),
                    help="box size factor range (log-uniform); below 1 covers the perception's "
                         "tracking box (the keypoints' box grown 10 %%), smaller than the silhouette")
    ap.add_argument("--box-shift", type=float, default=0.08)
    ap.add_argument("--ckpt-every", type=int, default=500)
    ap.add_argument("--keep", type=int, default=3, help="checkpoints kept besides latest")
    ap.add_argument("--val-every", type=int, default=1000)
    ap.add_argument("--val-count", type=int, default=256, help="val crops per validation")
    ap.add_argument("--log-every", type=int, default=20)
    ap.add_argument("--stop-after", type=int, default=None,
                    help="end this session after this many iterations (checkpointed; --resume goes on)")
    ap.add_argument("--stop-after-hours", type=float, default=None,
                    help="end this session after this many hours, at the next checkpoint")
    ap.add_argument("--train-split", default="train")
    ap.add_argument("--val-split", default="val")
    return ap.parse_args(argv)


# ---------------------------------------------------------------- samples


def colour_jitter(img, mask, rng):
    """Brightness, contrast, saturation, channel gains, blur and noise on a float HxWx3
    crop, only where the crop sees the image."""
    x = img.astype(np.float32)
    x *= rng.uniform(0.6, 1.4)
    m = x[mask].mean() if mask.any() else 0.0
    x = (x - m) * rng.uniform(0.7, 1.3) + m
    gray = x.mean(2, keepdims=True)
    x = gray + (x - gray) * rng.uniform(0.5, 1.5)
    x *= rng.uniform(0.9, 1.1, 3).astype(np.float32)
    if rng.uniform() < 0.25:
        k = np.array([0.25, 0.5, 0.25], np.float32)
        x = np.pad(x, ((1, 1), (1, 1), (0, 0)), mode="edge")
        x = k[0] * x[:, :-2] + k[1] * x[:, 1:-1] + k[2] * x[:, 2:]
        x = k[0] * x[:-2] + k[1] * x[1:-1] + k[2] * x[2:]
    sigma = rng.uniform(0.0, 6.0)
    if sigma > 0.5:
        x += rng.normal(0.0, sigma, x.shape).astype(np.float32)
    x[~mask] = 0.0
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


class SampleMaker:
    def __init__(self, cfg, samples, names=ds.CAR_KEYPOINT_NAMES):
        self.cfg = cfg
        self.samples = samples
        self.flip_perm = ds.flip_permutation(names)
        self.k = len(names)
        self.size = cfg["input_size"]
        self.hm = self.size // 4

    def make(self, sample, rng=None, image=None):
        """(input 3xSxS float32, targets Kxhxw float32, crop, keypoints as used (flipped),
        loss weights hxw float32)."""
        cfg = self.cfg
        img = ds.load_image(sample.image_path) if image is None else image
        kp = sample.keypoints.copy()
        box = cropmod.coco_box_edges(sample.bbox)
        w, h = img.shape[1], img.shape[0]
        if rng is not None and rng.uniform() < cfg["flip"]:
            img = img[:, ::-1]
            kp[:, 0] = (w - 1) - kp[:, 0]
            kp = kp[self.flip_perm]
            box = ((w - 1) - box[2], box[1], (w - 1) - box[0], box[3])
        if rng is not None and rng.uniform() < cfg["letterbox_frac"]:
            crop = cropmod.letterbox(w, h, self.size, self.size)
        else:
            if rng is not None:
                box = cropmod.jitter_box(box, rng, tuple(cfg["box_scale"]), 0.1, cfg["box_shift"])
            crop = cropmod.for_box(*box, cfg["crop_margin"], self.size, self.size)
            if crop is None:
                crop = cropmod.letterbox(w, h, self.size, self.size)
        pix = cropmod.crop_image(img, crop)
        if rng is not None:
            pix = colour_jitter(pix, cropmod.valid_mask(w, h, crop), rng)
        x = cropmod.normalise(pix, cfg["mean"], cfg["std"])
        xi, yi = crop.image_to_input(kp[:, 0], kp[:, 1])
        pts = np.stack([xi, yi], 1)
        t, _, _ = tg.heatmap_targets(pts, kp[:, 2] == 2, self.hm, self.hm,
                                     self.size, self.size, cfg["sigma"])
        w = tg.loss_weights(pts, kp[:, 2] > 0, self.hm, self.hm, self.size, self.size,
                            cfg.get("fg_weight", 0.0), cfg["sigma"])
        return x, t, crop, kp, w


def sample_index(seed, n, g):
    """Dataset index of global sample g: epochs are permutations seeded by (seed, epoch)."""
    epoch, pos = divmod(g, n)
    perm = np.random.default_rng([seed, 0x5eed, epoch]).permutation(n)
    return int(perm[pos])


def make_batch(maker, seed, iteration, batch):
    """Inputs, targets and per-cell loss weights (B x 1 x h x w) of one iteration."""
    xs, ts, ws = [], [], []
    n = len(maker.samples)
    for slot in range(batch):
        g = iteration * batch + slot
        rng = np.random.default_rng([seed, g])
        x, t, _, _, w = maker.make(maker.samples[sample_index(seed, n, g)], rng)
        xs.append(x)
        ts.append(t)
        ws.append(w[None])
    return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ts)), torch.from_numpy(np.stack(ws))


# ---------------------------------------------------------------- training


def lr_at(cfg, it):
    if it < cfg["warmup"]:
        return cfg["lr"] * (it + 1) / cfg["warmup"]
    p = min(1.0, (it - cfg["warmup"]) / max(1, cfg["iterations"] - cfg["warmup"]))
    return cfg["lr_min"] + 0.5 * (cfg["lr"] - cfg["lr_min"]) * (1.0 + math.cos(math.pi * p))


def build_model(cfg):
    return StackedHourglass(keypoints=len(ds.CAR_KEYPOINT_NAMES), stacks=cfg["stacks"],
                            features=cfg["features"], stem=cfg["stem"])


def validate(model, maker, val_samples, count):
    """Metrics of the last stack on an evenly spaced subset of the val split (GT box crops,
    no augmentation)."""
    if not val_samples:
        return None
    idx = np.linspace(0, len(val_samples) - 1, min(count, len(val_samples))).round().astype(int)
    idx = sorted(set(idx.tolist()))
    acc = metrics.Accumulator(ds.CAR_KEYPOINT_NAMES)
    model.eval()
    with torch.no_grad():
        for start in range(0, len(idx), 16):
            chunk = [val_samples[i] for i in idx[start:start + 16]]
            made = [maker.make(s) for s in chunk]
            x = torch.from_numpy(np.stack([m[0] for m in made])).contiguous(memory_format=torch.channels_last)
            hm = model(x)[-1].contiguous().numpy()
            for s, m, h in zip(chunk, made, hm):
                acc.add(h, m[2], s)
    model.train()
    return acc.summary()


def checkpoint_paths(ckpt_dir):
    return sorted(glob.glob(os.path.join(ckpt_dir, "ckpt_*.pt")))


def save_checkpoint(ckpt_dir, state, keep):
    os.makedirs(ckpt_dir, exist_ok=True)
    it = state["iteration"]
    path = os.path.join(ckpt_dir, f"ckpt_{it:07d}.pt")
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)
    latest = os.path.join(ckpt_dir, "latest.pt")
    tmp = latest + ".tmp"
    if os.path.lexists(tmp):
        os.remove(tmp)
    os.symlink(os.path.basename(path), tmp)
    os.replace(tmp, latest)
    for old in checkpoint_paths(ckpt_dir)[:-keep] if keep > 0 else []:
        os.remove(old)
    return path


def log(msg, stream=sys.stdout):
    stream.write(time.strftime("%Y-%m-%d %H:%M:%S ") + msg + "\n")
    stream.flush()


def main(argv=None):
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    state = None
    if args.resume == "latest" and not os.path.exists(os.path.join(args.ckpt_dir, "latest.pt")):
        # One command for first start and restarts.
        log(f"no checkpoint in {args.ckpt_dir}: starting a new run")
        args.resume = None
    if args.resume:
        path = os.path.join(args.ckpt_dir, "latest.pt") if args.resume == "latest" else args.resume
        state = torch.load(path, map_location="cpu")
        cfg = state["config"]
        if args.iterations != cfg["iterations"] and "--iterations" in (argv or sys.argv):
            log(f"iterations {cfg['iterations']} -> {args.iterations} (learning-rate schedule changes)")
            cfg["iterations"] = args.iterations
        log(f"resuming {path} at iteration {state['iteration']}")
    else:
        cfg = {k: v for k, v in vars(args).items()
               if k not in ("resume", "ckpt_dir", "threads", "stop_after", "stop_after_hours")}
        cfg["box_scale"] = list(cfg["box_scale"])
        cfg["mean"] = list(DEFAULT_MEAN)
        cfg["std"] = list(DEFAULT_STD)
        cfg["names"] = ds.CAR_KEYPOINT_NAMES
    # Where to read and log can change between sessions without changing the run.
    for k in ("data", "ckpt_every", "keep", "val_every", "val_count", "log_every"):
        cfg[k] = getattr(args, k)

    train_stamp = ds.annotations_stamp(cfg["data"], cfg["train_split"])
    train_samples = ds.read_split(cfg["data"], cfg["train_split"])
    try:
        val_samples = ds.read_split(cfg["data"], cfg["val_split"])
    except FileNotFoundError:
        val_samples = []
    if state is not None and state.get("train_count") not in (None, len(train_samples)):
        log(f"warning: the train split has {len(train_samples)} samples, the run started with "
            f"{state['train_count']}: the sample order differs from an uninterrupted run")
    if state is not None and state.get("threads") not in (None, args.threads):
        log(f"warning: {args.threads} threads, the checkpoint was written with {state['threads']}: "
            f"float sums run in another order, the run goes on close to but not bit for bit "
            f"as an uninterrupted one")
    maker = SampleMaker(cfg, train_samples)
    val_maker = SampleMaker(cfg, val_samples)

    torch.manual_seed(cfg["seed"])
    model = build_model(cfg).to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=cfg["lr"], weight_decay=cfg["weight_decay"])
    start = 0
    history = []
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        start = state["iteration"]
        history = state.get("val_history", [])
    else:
        if cfg.get("init"):
            model.load_state_dict(torch.load(cfg["init"], map_location="cpu")["model"])
            log(f"weights from {cfg['init']}")
        log(f"model: {cfg['stacks']} stacks x {cfg['features']} features, "
            f"{count_parameters(model) / 1e6:.3f} M parameters, "
            f"{count_macs(build_model(cfg), cfg['input_size']) / 1e9:.2f} GMAC")
    log(f"data {cfg['data']}: {len(train_samples)} train, {len(val_samples)} val samples; "
        f"{args.threads} threads, batch {cfg['batch']}, iterations {start}..{cfg['iterations']}")

    pool = concurrent.futures.ThreadPoolExecutor(1)
    pending = pool.submit(make_batch, maker, cfg["seed"], start, cfg["batch"]) if start < cfg["iterations"] else None
    t_window, n_window = time.time(), 0
    t_start = time.time()
    loss_sum, loss_n = 0.0, 0

    def snapshot(it):
        return {"model": model.state_dict(), "optimizer": opt.state_dict(), "iteration": it,
                "torch_rng": torch.get_rng_state(), "config": cfg, "val_history": history,
                "images_seen": it * cfg["batch"], "train_count": len(train_samples),
                "threads": args.threads,
                "dataset": ds.dataset_version(cfg["data"])}

    it = start
    for it in range(start, cfg["iterations"]):
        x, t, w = pending.result()
        if it + 1 < cfg["iterations"]:
            pending = pool.submit(make_batch, maker, cfg["seed"], it + 1, cfg["batch"])
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, it)
        x = x.contiguous(memory_format=torch.channels_last)
        outs = model(x)
        if cfg.get("fg_weight", 0.0) > 0.0:
            loss = sum(((o - t) ** 2 * w).mean() for o in outs)
        else:
            loss = sum(torch.nn.functional.mse_loss(o, t) for o in outs)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        loss_sum += float(loss)
        loss_n += 1
        n_window += cfg["batch"]
        done = it + 1
        if done % cfg["log_every"] == 0 or done == cfg["iterations"]:
            now = time.time()
            ips = n_window / max(now - t_window, 1e-9)
            eta = (cfg["iterations"] - done) * cfg["batch"] / max(ips, 1e-9)
            log(f"it {done}/{cfg['iterations']} loss {loss_sum / loss_n:.6f} lr {lr_at(cfg, it):.2e} "
                f"{ips:.2f} img/s ETA {eta / 3600:.2f} h")
            t_window, n_window = now, 0
            loss_sum, loss_n = 0.0, 0
        if done % cfg["val_every"] == 0 or done == cfg["iterations"]:
            tv = time.time()
            s = validate(model, val_maker, val_samples, cfg["val_count"])
            if s is not None:
                s["iteration"] = done
                history.append(s)
                log(f"val it {done}: {metrics.format_summary(s)} ({time.time() - tv:.0f} s)")
            t_window += time.time() - tv
        if done % cfg["ckpt_every"] == 0 or done == cfg["iterations"]:
            p = save_checkpoint(args.ckpt_dir, snapshot(done), cfg["keep"])
            log(f"checkpoint {p}")
            # A data set that grew (a larger `crossvs-sim dataset` run over the same folder)
            # is taken up here; the run is then reproducible from this checkpoint on.
            stamp = ds.annotations_stamp(cfg["data"], cfg["train_split"])
            if stamp is not None and stamp != train_stamp:
                try:
                    grown = ds.read_split(cfg["data"], cfg["train_split"])
                except (ValueError, KeyError) as e:
                    log(f"train annotations changed but do not read yet ({e}); next checkpoint")
                else:
                    log(f"train split re-read: {len(train_samples)} -> {len(grown)} samples")
                    train_stamp, train_samples = stamp, grown
                    maker.samples = grown
                    pending.cancel()
                    if done < cfg["iterations"]:
                        pending = pool.submit(make_batch, maker, cfg["seed"], done, cfg["batch"])
            if args.stop_after_hours is not None and time.time() - t_start > 3600 * args.stop_after_hours:
                log(f"stopping after {args.stop_after_hours} h at iteration {done} (--resume goes on)")
                break
        if args.stop_after is not None and done - start >= args.stop_after:
            if done % cfg["ckpt_every"] != 0 and done != cfg["iterations"]:
                p = save_checkpoint(args.ckpt_dir, snapshot(done), cfg["keep"])
                log(f"checkpoint {p}")
            log(f"stopping after {args.stop_after} iterations at {done} (--resume goes on)")
            break
    pool.shutdown(cancel_futures=True)
    log(f"session ends at iteration {it + 1 if it >= start else start} of {cfg['iterations']}, "
        f"{time.time() - t_start:.0f} s")
    with open(os.path.join(args.ckpt_dir, "val_history.json"), "w") as f:
        json.dump(history, f, indent=1)


if __name__ == "__main__":
    main()
