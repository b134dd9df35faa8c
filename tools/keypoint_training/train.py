#!/usr/bin/env python3
"""Trains the car keypoint hourglass on a `crossvs.keypoint_dataset.v1` (or COCO-keypoints)
folder, on the CPU or on a CUDA GPU.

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
from a checkpoint (model, optimiser, iteration, RNG state) continues bit for bit on the
CPU. On CUDA (`--device cuda`, or `auto` where a GPU is seen) the samples are the same but
cuDNN's kernels and mixed precision (`--amp bf16|fp16`) do not sum in a fixed order: such
runs are not bit-exact. Checkpoints load on either device (tensors are mapped to the CPU
first).

    python train.py --data DATA --ckpt-dir CKPT --device cuda --batch 64 --amp bf16 \
        --workers 14 --iterations 100000 --time-budget-s 360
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
    ap.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                    help="auto: cuda where torch.cuda.is_available(), else cpu")
    ap.add_argument("--amp", choices=["none", "bf16", "fp16"], default="none",
                    help="mixed precision autocast on CUDA (ignored on the CPU)")
    ap.add_argument("--workers", type=int, default=None,
                    help="data-loading processes, one sample each at a time; 0: one data thread "
                         "beside the step (the CPU default). Default on CUDA: the cores less two")
    ap.add_argument("--time-budget-s", type=float, default=None,
                    help="wall-clock seconds for this session: the schedule's length is set from "
                         "the measured speed so the cosine ends in time, and the session stops "
                         "(checkpointed) at the budget")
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


def load_checkpoint(path):
    """A checkpoint's dict with every tensor on the CPU, whichever device wrote it
    (torch >= 2.6 loads weights only by default; these hold configs and histories too)."""
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except TypeError:  # a torch without the weights_only argument
        return torch.load(path, map_location="cpu")


def resolve_device(name):
    """torch.device for --device; cuda asked for but not available is an error."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: torch.cuda.is_available() is False "
                         f"(torch {torch.__version__}); use --device cpu")
    return torch.device(name)


class SampleSet(torch.utils.data.Dataset):
    """Global sample g of the run as (input, targets, loss weights): the same function of
    (seed, g) as make_batch, so worker processes give the batches a data thread gives."""

    def __init__(self, maker, seed):
        self.maker = maker
        self.seed = seed

    def __len__(self):
        return 1 << 62

    def __getitem__(self, g):
        n = len(self.maker.samples)
        rng = np.random.default_rng([self.seed, g])
        x, t, _, _, w = self.maker.make(self.maker.samples[sample_index(self.seed, n, g)], rng)
        return torch.from_numpy(x), torch.from_numpy(t), torch.from_numpy(w[None])


class Batches:
    """Batches of iterations start, start+1, ...: one data thread beside the step
    (workers 0, the CPU recipe) or a torch DataLoader of worker processes."""

    def __init__(self, maker, seed, batch, start, end, workers, pin):
        self.maker, self.seed, self.batch, self.end = maker, seed, batch, end
        self.next_it = start
        self.loader = None
        self.pool = None
        if workers == 0:
            self.pool = concurrent.futures.ThreadPoolExecutor(1)
            self.pending = self._submit(start)
        else:
            sampler = range(start * batch, 1 << 62)
            self.loader = iter(torch.utils.data.DataLoader(
                SampleSet(maker, seed), batch_size=batch, sampler=sampler, drop_last=True,
                num_workers=workers, pin_memory=pin, prefetch_factor=4))

    def _submit(self, it):
        return self.pool.submit(make_batch, self.maker, self.seed, it, self.batch) if it < self.end else None

    def get(self):
        """The next iteration's (inputs, targets, weights)."""
        it = self.next_it
        self.next_it += 1
        if self.loader is not None:
            return next(self.loader)
        if self.pending is None:  # the schedule was lengthened past the old end
            self.pending = self._submit(it)
        x = self.pending.result()
        self.pending = self._submit(it + 1)
        return x

    def close(self):
        """Stops the data thread or the worker processes."""
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)
        self.loader = None


def build_model(cfg):
    return StackedHourglass(keypoints=len(ds.CAR_KEYPOINT_NAMES), stacks=cfg["stacks"],
                            features=cfg["features"], stem=cfg["stem"])


def validate(model, maker, val_samples, count, device=None, amp=None):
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
            if device is None or device.type == "cpu":
                hm = model(x)[-1].contiguous().numpy()
            else:
                with autocast(device, amp):
                    hm = model(x.to(device))[-1].float().contiguous().cpu().numpy()
            for s, m, h in zip(chunk, made, hm):
                acc.add(h, m[2], s)
    model.train()
    return acc.summary()


def autocast(device, amp):
    """Mixed-precision context on CUDA for --amp bf16/fp16; nothing on the CPU."""
    import contextlib

    if device.type != "cuda" or amp in (None, "none"):
        return contextlib.nullcontext()
    return torch.autocast("cuda", dtype=torch.bfloat16 if amp == "bf16" else torch.float16)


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
    device = resolve_device(args.device)
    if args.workers is None:
        args.workers = max(1, (os.cpu_count() or 1) - 2) if device.type == "cuda" else 0
    amp = args.amp if device.type == "cuda" else "none"
    if device.type == "cuda":
        # Fastest kernels for the fixed input size; CUDA runs are not bit-exact anyway.
        torch.backends.cudnn.benchmark = True
    t_start = time.time()
    state = None
    if args.resume == "latest" and not os.path.exists(os.path.join(args.ckpt_dir, "latest.pt")):
        # One command for first start and restarts.
        log(f"no checkpoint in {args.ckpt_dir}: starting a new run")
        args.resume = None
    if args.resume:
        path = os.path.join(args.ckpt_dir, "latest.pt") if args.resume == "latest" else args.resume
        state = load_checkpoint(path)
        cfg = state["config"]
        if args.iterations != cfg["iterations"] and "--iterations" in (argv or sys.argv):
            log(f"iterations {cfg['iterations']} -> {args.iterations} (learning-rate schedule changes)")
            cfg["iterations"] = args.iterations
        log(f"resuming {path} at iteration {state['iteration']}")
    else:
        cfg = {k: v for k, v in vars(args).items()
               if k not in ("resume", "ckpt_dir", "threads", "stop_after", "stop_after_hours",
                            "device", "amp", "workers", "time_budget_s")}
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
    if state is not None and state.get("device", "cpu") != device.type:
        log(f"note: the checkpoint was written on {state.get('device', 'cpu')}, this session runs on "
            f"{device.type}: the weights go on, not bit for bit")
    maker = SampleMaker(cfg, train_samples)
    val_maker = SampleMaker(cfg, val_samples)

    torch.manual_seed(cfg["seed"])
    model = build_model(cfg).to(memory_format=torch.channels_last)
    if device.type != "cpu":
        model = model.to(device)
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
            model.load_state_dict(load_checkpoint(cfg["init"])["model"])
            log(f"weights from {cfg['init']}")
        log(f"model: {cfg['stacks']} stacks x {cfg['features']} features, "
            f"{count_parameters(model) / 1e6:.3f} M parameters, "
            f"{count_macs(build_model(cfg), cfg['input_size']) / 1e9:.2f} GMAC")
    log(f"data {cfg['data']}: {len(train_samples)} train, {len(val_samples)} val samples; "
        f"{args.threads} threads, batch {cfg['batch']}, iterations {start}..{cfg['iterations']}")
    gpu = torch.cuda.get_device_name(device) if device.type == "cuda" else None
    log(f"device {device.type}" + (f" ({gpu}), amp {amp}, not bit-exact" if gpu else ", bit-exact resume")
        + f"; {args.workers} data workers" + (" (one data thread)" if args.workers == 0 else ""))

    def new_batches(first):
        return Batches(maker, cfg["seed"], cfg["batch"], first, cfg["iterations"], args.workers,
                       pin=device.type == "cuda")

    batches = new_batches(start)
    # fp16 needs loss scaling; bf16 has float32's range and does not.
    scaler = None
    if amp == "fp16":
        scaler = (torch.amp.GradScaler("cuda") if hasattr(torch.amp, "GradScaler")
                  else torch.cuda.amp.GradScaler())
    # With a time budget the schedule's length is set from the speed measured at these
    # shares of the budget, so the cosine reaches lr_min when the time is up.
    budget_marks = [0.1, 0.3, 0.6] if args.time_budget_s else []
    t_budget0 = time.time()
    it_budget0 = start
    t_window, n_window = time.time(), 0
    loss_sum, loss_n = 0.0, 0

    def snapshot(it):
        return {"model": model.state_dict(), "optimizer": opt.state_dict(), "iteration": it,
                "torch_rng": torch.get_rng_state(), "config": cfg, "val_history": history,
                "images_seen": it * cfg["batch"], "train_count": len(train_samples),
                "threads": args.threads, "device": device.type, "amp": amp, "gpu": gpu,
                "dataset": ds.dataset_version(cfg["data"])}

    it = start
    while it < cfg["iterations"]:
        x, t, w = batches.get()
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, it)
        if device.type != "cpu":
            # From the loader's pinned memory as it is, the layout changed on the GPU.
            x = x.to(device, non_blocking=True)
            t = t.to(device, non_blocking=True)
            w = w.to(device, non_blocking=True)
        x = x.contiguous(memory_format=torch.channels_last)
        with autocast(device, amp):
            outs = model(x)
        outs = [o.float() for o in outs] if amp != "none" else outs
        if cfg.get("fg_weight", 0.0) > 0.0:
            loss = sum(((o - t) ** 2 * w).mean() for o in outs)
        else:
            loss = sum(torch.nn.functional.mse_loss(o, t) for o in outs)
        opt.zero_grad(set_to_none=True)
        if scaler is not None:
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
        else:
            loss.backward()
            opt.step()
        loss_sum += float(loss)
        loss_n += 1
        n_window += cfg["batch"]
        done = it + 1
        it = done
        elapsed = time.time() - t_start
        if budget_marks and elapsed >= budget_marks[0] * args.time_budget_s and done > it_budget0:
            budget_marks.pop(0)
            rate = (done - it_budget0) / (time.time() - t_budget0)
            planned = min(args.iterations, done + int(rate * (args.time_budget_s - elapsed) * 0.97))
            planned = max(planned, done)
            if planned != cfg["iterations"]:
                log(f"time budget {args.time_budget_s:.0f} s: {rate:.2f} it/s, iterations "
                    f"{cfg['iterations']} -> {planned}")
                cfg["iterations"] = planned
                batches.end = planned
        out_of_time = args.time_budget_s is not None and elapsed >= args.time_budget_s
        if out_of_time and done < cfg["iterations"]:
            log(f"time budget {args.time_budget_s:.0f} s spent at iteration {done}: the schedule ends here")
            cfg["iterations"] = done
        if done % cfg["log_every"] == 0 or done == cfg["iterations"]:
            now = time.time()
            ips = n_window / max(now - t_window, 1e-9)
            eta = (cfg["iterations"] - done) * cfg["batch"] / max(ips, 1e-9)
            log(f"it {done}/{cfg['iterations']} loss {loss_sum / loss_n:.6f} lr {lr_at(cfg, done - 1):.2e} "
                f"{ips:.2f} img/s ETA {eta / 3600:.2f} h")
            t_window, n_window = now, 0
            loss_sum, loss_n = 0.0, 0
        if done % cfg["val_every"] == 0 or done == cfg["iterations"]:
            tv = time.time()
            s = validate(model, val_maker, val_samples, cfg["val_count"], device, amp)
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
                    batches.close()
                    batches = new_batches(done)
            if args.stop_after_hours is not None and time.time() - t_start > 3600 * args.stop_after_hours:
                log(f"stopping after {args.stop_after_hours} h at iteration {done} (--resume goes on)")
                break
        if args.stop_after is not None and done - start >= args.stop_after:
            if done % cfg["ckpt_every"] != 0 and done != cfg["iterations"]:
                p = save_checkpoint(args.ckpt_dir, snapshot(done), cfg["keep"])
                log(f"checkpoint {p}")
            log(f"stopping after {args.stop_after} iterations at {done} (--resume goes on)")
            break
    batches.close()
    log(f"session ends at iteration {it} of {cfg['iterations']}, "
        f"{time.time() - t_start:.0f} s")
    with open(os.path.join(args.ckpt_dir, "val_history.json"), "w") as f:
        json.dump(history, f, indent=1)


if __name__ == "__main__":
    main()
