"""The GDR-Net network in plain PyTorch (no pretrained weights exist offline; torchvision and
timm do not import beside the CPU torch): a ResNet-18-layout backbone with GroupNorm, the
geometry head (visible mask, full mask, normalised XYZ, surface-region logits; class-aware, the
ROI's class gathered), and Patch-PnP regressing the allocentric 6D rotation and SITE
(GDRNPP `core/gdrn_modeling/models/`: `TopDownDoubleMaskXyzRegionHead`, `ConvPnPNet`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass
class NetShape:
    """Sizes of the network (the preset's)."""

    widths: tuple = (32, 64, 128, 256)
    """Backbone stage widths (ResNet-18 layout, two blocks per stage)."""
    head_ch: int = 64
    """Channels of the geometry head's convs."""
    pnp_ch: int = 64
    """Channels of Patch-PnP's convs."""
    fc: tuple = (256, 128)
    """Patch-PnP's fully connected widths."""
    regions: int = 32
    """Surface regions (farthest points) per object."""
    n_classes: int = 1
    """Objects the class-aware head predicts."""
    in_res: int = 128
    """ROI input side (px); the head outputs in_res / 4."""


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, min(32, c // 4)), c)


class Block(nn.Module):
    """A ResNet basic block with GroupNorm."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.n1 = _gn(cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.n2 = _gn(cout)
        self.skip = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _gn(cout))
                     if stride != 1 or cin != cout else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.n1(self.c1(x)))
        return F.relu(self.n2(self.c2(y)) + self.skip(x))


class Backbone(nn.Module):
    """Stride-32 features: a stride-4 stem, then four stages of two blocks."""

    def __init__(self, widths: tuple):
        super().__init__()
        w0 = widths[0]
        # ReLU after the pooling: max and ReLU commute (values and gradients alike), and at a
        # quarter of the pixels the ReLU costs a quarter (it was a tenth of a CPU step)
        self.stem = nn.Sequential(nn.Conv2d(3, w0, 7, 2, 3, bias=False), _gn(w0),
                                  nn.MaxPool2d(3, 2, 1), nn.ReLU())
        layers, cin = [], w0
        for i, w in enumerate(widths):
            layers += [Block(cin, w, 1 if i == 0 else 2), Block(w, w, 1)]
            cin = w
        self.stages = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


class GeometryHead(nn.Module):
    """Three x2 upsamplings (stride 32 -> 4), each with two conv + GN + GELU, then a 1x1 output
    of [vis mask | full mask | xyz(3) | regions + 1] per class."""

    def __init__(self, cin: int, ch: int, regions: int, n_classes: int):
        super().__init__()
        self.per_class = 5 + regions + 1
        ups, c = [], cin
        for i in range(3):
            ups += [nn.ConvTranspose2d(c, ch, 3, 2, 1, output_padding=1) if i == 0 else
                    nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                    nn.Conv2d(ch, ch, 3, 1, 1, bias=False), _gn(ch), nn.GELU(),
                    nn.Conv2d(ch, ch, 3, 1, 1, bias=False), _gn(ch), nn.GELU()]
            c = ch
        self.up = nn.Sequential(*ups)
        self.out = nn.Conv2d(ch, self.per_class * n_classes, 1)
        nn.init.normal_(self.out.weight, std=0.01)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor, cls: torch.Tensor) -> dict[str, torch.Tensor]:
        f = self.up(x)
        b, c, h, w = f.shape
        # the 1x1 output of the ROI's class alone, as a batched matrix product: the conv of
        # every class and the gather of one took 9.4 ms of a lite step on 2 CPU threads at 2
        # classes (the gradient scattered into the other classes' zeros, a layout copy), this
        # 3.5; the values are the same sums. f's permute is a view for channels-last features.
        # index_select, not [cls]: the backward of the latter adds repeated classes in a
        # racing order on the CPU (not deterministic); index_add's order is fixed
        wt = self.out.weight.view(-1, self.per_class * c).index_select(0, cls).view(
            b, self.per_class, c)                                      # (B,P,C)
        bias = self.out.bias.view(-1, self.per_class).index_select(0, cls)   # (B,P)
        y = torch.baddbmm(bias[:, None], f.permute(0, 2, 3, 1).reshape(b, h * w, c),
                          wt.transpose(1, 2))                          # (B,HW,P)
        y = y.view(b, h, w, self.per_class).permute(0, 3, 1, 2)
        return {"out_vis": y[:, 0], "out_full": y[:, 1], "out_xyz": y[:, 2:5],
                "out_region": y[:, 5:]}


class PatchPnP(nn.Module):
    """[xyz(3) | 2D coordinates(2) | region probabilities] -> allocentric rot6d and SITE."""

    def __init__(self, regions: int, ch: int, fc: tuple, out_res: int):
        super().__init__()
        convs, c = [], 5 + regions
        for _ in range(3):
            convs += [nn.Conv2d(c, ch, 3, 2, 1, bias=False), _gn(ch), nn.GELU()]
            c = ch
        self.convs = nn.Sequential(*convs)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(ch * (out_res // 8) ** 2, fc[0]),
                                nn.GELU(), nn.Linear(fc[0], fc[1]), nn.GELU())
        self.rot = nn.Linear(fc[1], 6)
        self.site = nn.Linear(fc[1], 3)

    def forward(self, xyz: torch.Tensor, coord2d: torch.Tensor, region_logits: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        att = F.softmax(region_logits, 1)[:, 1:]
        h = self.fc(self.convs(torch.cat([xyz, coord2d, att], 1)))
        return self.rot(h), self.site(h)


class GDRNet(nn.Module):
    """ROI (B,3,in,in) in [0,1], 2D coordinates (B,2,out,out) and class (B) -> every output,
    keyed `out_` (the targets of `pose.data.RoiBatch` are `gt_`): out_vis, out_full
    (B,out,out) raw mask scores, out_xyz (B,3,out,out) normalised coordinates (logits),
    out_region (B,R+1,out,out) logits, out_rot6d (B,6) allocentric, out_site (B,3)."""

    def __init__(self, shape: NetShape):
        super().__init__()
        self.shape = shape
        self.backbone = Backbone(shape.widths)
        self.head = GeometryHead(shape.widths[-1], shape.head_ch, shape.regions, shape.n_classes)
        self.pnp = PatchPnP(shape.regions, shape.pnp_ch, shape.fc, shape.in_res // 4)

    def forward(self, roi: torch.Tensor, coord2d: torch.Tensor, cls: torch.Tensor
                ) -> dict[str, torch.Tensor]:
        out = self.head(self.backbone(roi), cls)
        out["out_rot6d"], out["out_site"] = self.pnp(out["out_xyz"], coord2d, out["out_region"])
        return out
