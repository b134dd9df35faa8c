"""A small stacked hourglass (Newell et al. 2016) with a light stem.

- residual(in, out): pre-activation bottleneck, BN-ReLU-conv1x1(out/2)-BN-ReLU-conv3x3(out/2)
  -BN-ReLU-conv1x1(out), plus a 1x1 conv on the skip when in != out (as in the original
  Torch code and perception_proc/models/make_hourglass_model.py).
- light stem (256 -> 64): conv 3x3/2 (3 -> stem) + BN-ReLU at 128x128, residual
  stem -> F, max-pool 2, residual F -> F. Newell's stem (7x7 conv, three residuals at 128
  channels) is about half the cost of a 128-channel model; this one is about 0.3 GMAC at
  F = 64.
- per stack: hourglass of depth 4, a residual, conv 1x1 + BN-ReLU, conv 1x1 to K heatmaps
  (linear: targets are in [0, 1], the peak value is the confidence); between stacks the
  features are merged back by two 1x1 convs (intermediate supervision: every stack's
  heatmaps are an output and get a loss).
- the heads start near zero (weights N(0, 1e-3), zero bias): with PyTorch's default init a
  2 x 32 model did not yet separate 32 training images after 800 steps; with this one it
  located all their visible keypoints within 2 cells after 400.

2 stacks x 64 channels at 256x256 input: 0.44 M parameters, about 0.7 GMAC.
"""

import torch
from torch import nn
import torch.nn.functional as F


class Residual(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        mid = max(cout // 2, 1)
        self.bn1 = nn.BatchNorm2d(cin)
        self.conv1 = nn.Conv2d(cin, mid, 1)
        self.bn2 = nn.BatchNorm2d(mid)
        self.conv2 = nn.Conv2d(mid, mid, 3, padding=1)
        self.bn3 = nn.BatchNorm2d(mid)
        self.conv3 = nn.Conv2d(mid, cout, 1)
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else None

    def forward(self, x):
        y = self.conv1(F.relu(self.bn1(x)))
        y = self.conv2(F.relu(self.bn2(y)))
        y = self.conv3(F.relu(self.bn3(y)))
        return y + (x if self.skip is None else self.skip(x))


class Hourglass(nn.Module):
    def __init__(self, depth, f):
        super().__init__()
        self.up1 = Residual(f, f)
        self.low1 = Residual(f, f)
        self.low2 = Hourglass(depth - 1, f) if depth > 1 else Residual(f, f)
        self.low3 = Residual(f, f)

    def forward(self, x):
        up1 = self.up1(x)
        low = self.low3(self.low2(self.low1(F.max_pool2d(x, 2))))
        return up1 + F.interpolate(low, scale_factor=2, mode="nearest")


class StackedHourglass(nn.Module):
    def __init__(self, keypoints=14, stacks=2, features=64, stem=32, depth=4):
        super().__init__()
        self.config = {"keypoints": keypoints, "stacks": stacks, "features": features,
                       "stem": stem, "depth": depth}
        self.stem_conv = nn.Conv2d(3, stem, 3, stride=2, padding=1)
        self.stem_bn = nn.BatchNorm2d(stem)
        self.stem_res1 = Residual(stem, features)
        self.stem_res2 = Residual(features, features)
        self.hourglasses = nn.ModuleList(Hourglass(depth, features) for _ in range(stacks))
        self.post = nn.ModuleList(Residual(features, features) for _ in range(stacks))
        self.lin = nn.ModuleList(
            nn.Sequential(nn.Conv2d(features, features, 1), nn.BatchNorm2d(features), nn.ReLU())
            for _ in range(stacks))
        self.heads = nn.ModuleList(nn.Conv2d(features, keypoints, 1) for _ in range(stacks))
        for head in self.heads:
            # Start at the all-zero heatmaps that nearly every cell's target is: with the default
            # init the heads output about 0.45 everywhere, and Adam spends thousands of steps
            # (about lr per step) removing that offset before any peak is learnt.
            nn.init.normal_(head.weight, std=1e-3)
            nn.init.zeros_(head.bias)
        self.merge_feat = nn.ModuleList(nn.Conv2d(features, features, 1) for _ in range(stacks - 1))
        self.merge_pred = nn.ModuleList(nn.Conv2d(keypoints, features, 1) for _ in range(stacks - 1))

    def forward(self, x):
        x = F.relu(self.stem_bn(self.stem_conv(x)))
        x = self.stem_res1(x)
        x = self.stem_res2(F.max_pool2d(x, 2))
        outputs = []
        for s, hg in enumerate(self.hourglasses):
            y = self.lin[s](self.post[s](hg(x)))
            heat = self.heads[s](y)
            outputs.append(heat)
            if s + 1 < len(self.hourglasses):
                x = x + self.merge_feat[s](y) + self.merge_pred[s](heat)
        return outputs


def count_parameters(model):
    return sum(p.numel() for p in model.parameters())


def count_macs(model, size=256):
    """Multiply-accumulates of one forward pass (convolutions only: the rest is small)."""
    total = [0]

    def hook(mod, inp, out):
        k = mod.kernel_size[0] * mod.kernel_size[1]
        total[0] += out.numel() // out.shape[0] * (mod.in_channels // mod.groups) * k

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    was_training = model.training
    model.eval()
    with torch.no_grad():
        model(torch.zeros(1, 3, size, size))
    model.train(was_training)
    for h in handles:
        h.remove()
    return total[0]
