"""The bundled networks (torch): the detectors, the 2D keypoint regressors and their vector-field,
NOCS and dense-pose variants on the same trunk, and an RGB-D keypoint voter. Each ``forward``
already produces the exported contract tensors."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812

from service.kinds.crop import CropWindow
from training.backbone import (
    CHANNELS,
    TAP_4,
    TAP_8,
    TAP_16,
    TAP_32,
    MobileNetV2Features,
    freeze_until,
)

NUM_CLASSES = 8
NUM_KP = 9


def conv_bn(cin: int, cout: int, k: int = 3, s: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, s, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class Residual(nn.Module):
    """Two 3x3 convs with an identity shortcut."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.a = conv_bn(c, c)
        self.b = nn.Sequential(nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.b(self.a(x)))


def stage(cin: int, cout: int, blocks: int) -> nn.Sequential:
    return nn.Sequential(conv_bn(cin, cout, 3, 2), *[Residual(cout) for _ in range(blocks)])


class Detector(nn.Module):
    """Anchor-free detector with heads at stride 8 and 16 (CenterNet-style assignment).

    forward(images [B,3,H,W] normalised) -> [B, 4 + C, A]: cx, cy, w, h in input pixels, then
    sigmoid class scores; anchors are the stride-8 cells (row-major) then the stride-16 cells.
    ``forward_raw`` gives the training tensors per head.
    """

    strides = (8, 16)

    def __init__(self, num_classes: int = NUM_CLASSES, width: int = 32) -> None:
        super().__init__()
        w = self.width = width
        self.c = num_classes
        self.stem = nn.Sequential(conv_bn(3, w // 2, 3, 2), stage(w // 2, w, 1))  # /4
        self.s8 = stage(w, 2 * w, 2)  # /8
        self.s16 = stage(2 * w, 4 * w, 2)  # /16
        self.s32 = stage(4 * w, 4 * w, 1)  # /32
        self.lat16 = conv_bn(8 * w, 3 * w, 1)
        self.lat8 = conv_bn(3 * w + 2 * w, 2 * w, 1)
        self.p16 = Residual(3 * w)
        self.p8 = Residual(2 * w)
        self.head8 = nn.Sequential(conv_bn(2 * w, 2 * w), nn.Conv2d(2 * w, num_classes + 4, 1))
        self.head16 = nn.Sequential(conv_bn(3 * w, 3 * w), nn.Conv2d(3 * w, num_classes + 4, 1))
        for head in (self.head8, self.head16):
            nn.init.constant_(head[-1].bias[:num_classes], -4.0)
            nn.init.zeros_(head[-1].bias[num_classes:])

    def forward_raw(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Per head [B, C + 4, h, w]: class logits, then dx, dy (cells), log w, log h (cells)."""
        c8 = self.s8(self.stem(x))
        c16 = self.s16(c8)
        c32 = self.s32(c16)
        p16 = self.p16(self.lat16(torch.cat([c16, F.interpolate(c32, size=c16.shape[-2:])], 1)))
        p8 = self.p8(self.lat8(torch.cat([c8, F.interpolate(p16, size=c8.shape[-2:])], 1)))
        return [self.head8(p8), self.head16(p16)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = []
        for raw, s in zip(self.forward_raw(x), self.strides, strict=True):
            B, _, h, w = raw.shape
            gy = torch.arange(h, dtype=raw.dtype, device=raw.device).view(1, h, 1).expand(1, h, w)
            gx = torch.arange(w, dtype=raw.dtype, device=raw.device).view(1, 1, w).expand(1, h, w)
            cls = torch.sigmoid(raw[:, : self.c])
            d = raw[:, self.c :]
            cx = (gx + 0.5 + d[:, 0]) * s
            cy = (gy + 0.5 + d[:, 1]) * s
            bw = torch.exp(d[:, 2].clamp(max=6.0)) * s
            bh = torch.exp(d[:, 3].clamp(max=6.0)) * s
            box = torch.stack([cx, cy, bw, bh], 1)
            outs.append(torch.cat([box, cls], 1).flatten(2))
        return torch.cat(outs, 2)


class MobileDetector(Detector):
    """The same heads and output contract as :class:`Detector` on an ImageNet-pretrained
    MobileNetV2 (training.backbone) with a small top-down neck; ``features[0..frozen]`` keep
    their ImageNet weights and statistics, the later blocks are fine-tuned."""

    def __init__(
        self,
        num_classes: int = NUM_CLASSES,
        width: int = 64,
        frozen: int = TAP_16,
        pretrained: bool = True,
    ) -> None:
        nn.Module.__init__(self)
        w = self.width = width
        self.c, self.frozen = num_classes, frozen
        self.backbone = MobileNetV2Features()
        if pretrained:
            from training.backbone import load_imagenet

            load_imagenet(self.backbone)
        freeze_until(self.backbone, frozen)
        self.lat32 = conv_bn(CHANNELS[TAP_32], 2 * w, 1)
        self.lat16 = conv_bn(CHANNELS[TAP_16] + 2 * w, 2 * w, 1)
        self.lat8 = conv_bn(CHANNELS[TAP_8] + 2 * w, w, 1)
        self.p16 = Residual(2 * w)
        self.p8 = Residual(w)
        self.head16 = nn.Sequential(conv_bn(2 * w, 2 * w), nn.Conv2d(2 * w, num_classes + 4, 1))
        self.head8 = nn.Sequential(conv_bn(w, w), nn.Conv2d(w, num_classes + 4, 1))
        for head in (self.head8, self.head16):
            nn.init.constant_(head[-1].bias[:num_classes], -4.0)
            nn.init.zeros_(head[-1].bias[num_classes:])

    def train(self, mode: bool = True) -> MobileDetector:
        super().train(mode)
        freeze_until(self.backbone, self.frozen)  # frozen BatchNorms keep ImageNet statistics
        return self

    def forward_raw(self, x: torch.Tensor) -> list[torch.Tensor]:
        c8, c16, c32 = self.backbone.forward_taps(x)
        top = F.interpolate(self.lat32(c32), size=c16.shape[-2:])
        p16 = self.p16(self.lat16(torch.cat([c16, top], 1)))
        p8 = self.p8(self.lat8(torch.cat([c8, F.interpolate(p16, size=c8.shape[-2:])], 1)))
        return [self.head8(p8), self.head16(p16)]


def build_detector(arch: str, width: int | None = None, pretrained: bool = True) -> Detector:
    """``scratch``: the first bundled detector; ``mobilenetv2``: the pretrained one."""
    if arch == "mobilenetv2":
        return MobileDetector(width=width or 64, pretrained=pretrained)
    if arch == "scratch":
        return Detector(width=width or 32)
    raise ValueError(f"unknown detector architecture {arch!r}")


class Keypoints2D(nn.Module):
    """RGB crop [B,3,S,S] -> keypoints [B,C,K,2] crop-normalised, confidence [B,C,K] in 0..1.

    A small encoder-decoder predicts, at every cell of a stride-4 map, an offset from the cell to
    each keypoint and a vote weight; a keypoint is the weighted mean of its votes (translation
    equivariant, so it learns from far fewer samples than a global regressor). Confidence is
    exp(-spread / 0.05) of the weighted votes.
    """

    def __init__(
        self, size: int = 64, num_classes: int = NUM_CLASSES, num_kp: int = NUM_KP, width: int = 16
    ) -> None:
        super().__init__()
        w = width
        self.c, self.k, self.size = num_classes, num_kp, size
        self.s2 = nn.Sequential(conv_bn(3, w, 3, 2), Residual(w))  # /2
        self.s4 = stage(w, 2 * w, 1)  # /4
        self.s8 = stage(2 * w, 4 * w, 2)  # /8
        self.s16 = stage(4 * w, 6 * w, 2)  # /16
        self.up8 = conv_bn(6 * w + 4 * w, 4 * w, 1)
        self.up4 = conv_bn(4 * w + 2 * w, 4 * w, 1)
        self.refine = Residual(4 * w)
        self.offset = nn.Conv2d(4 * w, num_classes * num_kp * 2, 1)
        self.weight = nn.Conv2d(4 * w, num_classes, 1)
        self.seg = nn.Conv2d(4 * w, 1, 1)
        g = size // 4
        centres = (torch.arange(g, dtype=torch.float32) + 0.5) / g
        self.register_buffer("grid_x", centres.view(1, g).expand(g, g).reshape(1, 1, 1, -1))
        self.register_buffer("grid_y", centres.view(g, 1).expand(g, g).reshape(1, 1, 1, -1))

    def features4(self, image: torch.Tensor) -> torch.Tensor:
        f4 = self.s4(self.s2(image))
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        u8 = self.up8(torch.cat([f8, F.interpolate(f16, size=f8.shape[-2:])], 1))
        return self.refine(self.up4(torch.cat([f4, F.interpolate(u8, size=f4.shape[-2:])], 1)))

    def vote_planes(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(votes [B,C,K,2,M] crop-normalised, x then y planes, weights [B,C,M] summing to 1,
        seg [B,M]); M = (S/4)^2 cells, row-major."""
        u4 = self.features4(image)
        B = image.shape[0]
        off = self.offset(u4).flatten(2).view(B, self.c, self.k, 2, -1)
        votes = off + torch.cat([self.grid_x, self.grid_y], 2).unsqueeze(0)
        seg = self.seg(u4).flatten(1)
        logits = self.weight(u4).flatten(2) + F.logsigmoid(seg).unsqueeze(1)
        return votes, torch.softmax(logits, 2), seg

    def forward_votes(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(votes [B,C,K,M,2] crop-normalised, weights [B,C,M] summing to 1, seg [B,M])."""
        votes, wts, seg = self.vote_planes(image)
        return votes.transpose(3, 4), wts, seg

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # the weighted means and spreads as matrix products over the cells, on the votes laid
        # out cells-last: the same sums as (votes * w).sum over [B,C,K,M,2], without the
        # broadcasts over an interleaved last axis that cost onnxruntime ~45% of the model
        votes, wts, _ = self.vote_planes(image)
        B, C, K = votes.shape[:3]
        planes = votes.flatten(2, 3)  # [B,C,2K,M]
        w = wts.unsqueeze(-1)  # [B,C,M,1]
        mean = torch.matmul(planes, w)  # [B,C,2K,1]
        dev = planes - mean
        var = torch.matmul(dev * dev, w).view(B, C, K, 2).sum(-1)
        spread = var.clamp(min=1e-12).sqrt()
        return mean.view(B, C, K, 2), torch.exp(-spread / 0.05)


class MobileKeypoints2D(Keypoints2D):
    """:class:`Keypoints2D`'s voting head and outputs on ImageNet-pretrained MobileNetV2 features
    (strides 4, 8 and 16, upsampled to stride 4); ``features[0..frozen]`` stay frozen."""

    def __init__(
        self,
        size: int = 128,
        num_classes: int = NUM_CLASSES,
        num_kp: int = NUM_KP,
        width: int = 64,
        frozen: int = TAP_8,
        pretrained: bool = True,
    ) -> None:
        nn.Module.__init__(self)
        w = width
        self.c, self.k, self.size, self.frozen = num_classes, num_kp, size, frozen
        self.backbone = MobileNetV2Features()
        if pretrained:
            from training.backbone import load_imagenet

            load_imagenet(self.backbone)
        freeze_until(self.backbone, frozen)
        self.lat16 = conv_bn(CHANNELS[TAP_16], w, 1)
        self.lat8 = conv_bn(CHANNELS[TAP_8] + w, w, 1)
        self.lat4 = conv_bn(CHANNELS[TAP_4] + w, w, 1)
        self.refine = Residual(w)
        self.offset = nn.Conv2d(w, num_classes * num_kp * 2, 1)
        self.weight = nn.Conv2d(w, num_classes, 1)
        self.seg = nn.Conv2d(w, 1, 1)
        g = size // 4
        centres = (torch.arange(g, dtype=torch.float32) + 0.5) / g
        self.register_buffer("grid_x", centres.view(1, g).expand(g, g).reshape(1, 1, 1, -1))
        self.register_buffer("grid_y", centres.view(g, 1).expand(g, g).reshape(1, 1, 1, -1))

    def train(self, mode: bool = True) -> MobileKeypoints2D:
        super().train(mode)
        freeze_until(self.backbone, self.frozen)
        return self

    def features4(self, image: torch.Tensor) -> torch.Tensor:
        c4, c8, c16 = self.backbone.run(image, (TAP_4, TAP_8, TAP_16))
        u8 = self.lat8(torch.cat([c8, F.interpolate(self.lat16(c16), size=c8.shape[-2:])], 1))
        return self.refine(self.lat4(torch.cat([c4, F.interpolate(u8, size=c4.shape[-2:])], 1)))


class MobileVectorField(MobileKeypoints2D):
    """PVNet-style ``vectorfield`` model on :class:`MobileKeypoints2D`'s trunk (same parameter
    names, so it starts from a trained ``lmo-kp2d``): per class, an object mask and, at every
    cell of the stride-4 map, a unit vector towards each keypoint.

    forward(image [B,3,S,S]) -> (mask [B,C,M,M] probability, vectors [B,C,2K,M,M] unit (dx, dy)
    per keypoint), M = S/4; map cell j covers crop pixels 4j..4j+3 (docs/model-contracts.md).
    """

    def __init__(self, size: int = 128, width: int = 64, **trunk: Any) -> None:
        """``trunk``: :class:`MobileKeypoints2D`'s other arguments (classes, keypoints, frozen
        blocks, pretrained)."""
        super().__init__(size=size, width=width, **trunk)
        del self.offset, self.weight, self.seg, self.grid_x, self.grid_y
        self.vec = nn.Conv2d(width, self.c * self.k * 2, 1)
        self.mask = nn.Conv2d(width, self.c, 1)
        m = size // 4
        # cell centres, crop-normalised like the keypoint targets: the service's rule on a unit
        # window
        j = np.arange(m)
        centres = torch.from_numpy(CropWindow(0.0, 0.0, 1.0).map_to_image_px(j, j, m, size)[0])
        centres = centres.float()
        self.register_buffer("cell_x", centres.view(1, m).expand(m, m).clone())
        self.register_buffer("cell_y", centres.view(m, 1).expand(m, m).clone())

    def forward_raw(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(vectors [B,C,K,2,M,M] unnormalised, mask logits [B,C,M,M])."""
        u4 = self.features4(image)
        B, _, m, _ = u4.shape
        return self.vec(u4).view(B, self.c, self.k, 2, m, m), self.mask(u4)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # type: ignore[override]
        vec, logits = self.forward_raw(image)
        vec = vec / vec.norm(dim=3, keepdim=True).clamp(min=1e-6)
        B, C, K, _, m, _ = vec.shape
        return torch.sigmoid(logits), vec.reshape(B, C, 2 * K, m, m)


class MobileNOCS(MobileKeypoints2D):
    """NOCS model on :class:`MobileKeypoints2D`'s trunk (started from a trained ``lmo-kp2d``):
    per class an object mask and normalised object coordinates at every cell of the stride-4
    map; the service fits them to the depth points with Umeyama.

    forward(image [B,3,S,S]) -> (nocs [B,C,3,M,M] in 0..1, mask [B,C,M,M] probability), M = S/4.
    """

    def __init__(self, size: int = 128, width: int = 64, **trunk: Any) -> None:
        super().__init__(size=size, width=width, **trunk)
        del self.offset, self.weight, self.seg, self.grid_x, self.grid_y
        self.nocs = nn.Conv2d(width, self.c * 3, 1)
        self.mask = nn.Conv2d(width, self.c, 1)

    def forward_raw(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(NOCS logits [B,C,3,M,M], mask logits [B,C,M,M])."""
        u4 = self.features4(image)
        B, _, m, _ = u4.shape
        return self.nocs(u4).view(B, self.c, 3, m, m), self.mask(u4)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # type: ignore[override]
        nocs, logits = self.forward_raw(image)
        return torch.sigmoid(nocs), torch.sigmoid(logits)


def quat_xyzw_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [..., 3, 3] of quaternions ``q`` [..., 4] ``(x, y, z, w)`` (normalised
    here)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-8)
    x, y, z, w = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z),
        2 * (x * y - z * w),
        2 * (x * z + y * w),
        2 * (x * y + z * w),
        1 - 2 * (x * x + z * z),
        2 * (y * z - x * w),
        2 * (x * z - y * w),
        2 * (y * z + x * w),
        1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, -1).view(*q.shape[:-1], 3, 3)


class MobileDensePose(MobileKeypoints2D):
    """DenseFusion-style ``densepose`` model on :class:`MobileKeypoints2D`'s trunk (started from
    a trained ``lmo-nocs``): each depth point's colour feature, sampled from the stride-4 map at
    the point's crop pixel (pixel-wise fusion), joins a PointNet feature of the point and a
    global feature pooled over all points; per point and class the head predicts a rotation,
    the translation from the point to the object's origin, and a confidence.

    forward(image [B,3,S,S], points [B,N,3] m minus their centroid, points_uv [B,N,2] each
    point's input pixel (u, v), pixel i's centre at i) -> (rotation [B,C,N,4] unit quaternion
    xyzw, translation [B,C,N,3] m from the point, confidence [B,C,N] 0..1: the pose's
    confidence times the point's probability of lying on the object).
    """

    def __init__(self, size: int = 128, width: int = 64, **trunk: Any) -> None:
        super().__init__(size=size, width=width, **trunk)
        del self.offset, self.weight, self.seg, self.grid_x, self.grid_y
        c = self.c
        self.geo = nn.Sequential(
            nn.Conv1d(3, 64, 1), nn.ReLU(inplace=True), nn.Conv1d(64, 128, 1), nn.ReLU(inplace=True)
        )
        self.col = nn.Sequential(nn.Conv1d(width, 128, 1), nn.ReLU(inplace=True))
        self.glob = nn.Sequential(nn.Conv1d(256, 512, 1), nn.ReLU(inplace=True))
        self.head = nn.Sequential(
            nn.Conv1d(256 + 512, 256, 1),
            nn.ReLU(inplace=True),
            nn.Conv1d(256, 128, 1),
            nn.ReLU(inplace=True),
        )
        self.rot = nn.Conv1d(128, c * 4, 1)
        self.trans = nn.Conv1d(128, c * 3, 1)
        self.conf = nn.Conv1d(128, c, 1)
        self.seg = nn.Conv1d(128, 1, 1)
        with torch.no_grad():  # start at the identity rotation and a zero offset
            self.rot.weight.mul_(0.1)
            self.rot.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 1.0]).repeat(c))
            self.trans.weight.mul_(0.1)
            self.trans.bias.zero_()

    def forward_raw(
        self, image: torch.Tensor, points: torch.Tensor, points_uv: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(quaternions [B,C,N,4] unnormalised, translations [B,C,N,3] m, confidence logits
        [B,C,N], on-object logits [B,N])."""
        B, N, _ = points.shape
        u4 = self.features4(image)
        s = float(self.size)
        grid = ((points_uv + 0.5) * (2.0 / s) - 1.0).view(B, 1, N, 2)  # the map's own extent
        colour = F.grid_sample(u4, grid, mode="bilinear", align_corners=False).view(B, -1, N)
        local = torch.cat([self.geo(points.transpose(1, 2) * 10.0), self.col(colour)], 1)
        g = self.glob(local).mean(2, keepdim=True).expand(-1, -1, N)
        h = self.head(torch.cat([local, g], 1))
        c = self.c
        quat = self.rot(h).view(B, c, 4, N).transpose(2, 3)
        trans = 0.1 * self.trans(h).view(B, c, 3, N).transpose(2, 3)
        return quat, trans, self.conf(h), self.seg(h).squeeze(1)

    def forward(  # type: ignore[override]
        self, image: torch.Tensor, points: torch.Tensor, points_uv: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        quat, trans, conf, seg = self.forward_raw(image, points, points_uv)
        quat = quat / quat.norm(dim=-1, keepdim=True).clamp(min=1e-8)
        confidence = torch.sigmoid(conf) * torch.sigmoid(seg).unsqueeze(1)
        return quat, trans, confidence


class Keypoints3D(nn.Module):
    """RGB crop [B,3,S,S] + points [B,N,3] (m, minus centroid) -> keypoints [B,C,K,3] (m, minus
    centroid) and confidence [B,C,K].

    Every point votes for each keypoint with an offset (PVN3D/DON6D-style); votes are averaged
    with learned per-point weights, so translation = point centroid + a predicted residual.
    """

    def __init__(
        self, size: int = 64, num_classes: int = NUM_CLASSES, num_kp: int = NUM_KP, width: int = 16
    ) -> None:
        super().__init__()
        w = width
        self.c, self.k = num_classes, num_kp
        self.rgb = nn.Sequential(
            conv_bn(3, w, 3, 2),
            stage(w, 2 * w, 1),
            stage(2 * w, 4 * w, 1),
            stage(4 * w, 8 * w, 1),
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
        )
        self.local = nn.Sequential(
            nn.Conv1d(3, 64, 1), nn.ReLU(inplace=True), nn.Conv1d(64, 128, 1), nn.ReLU(inplace=True)
        )
        self.glob = nn.Sequential(nn.Conv1d(128, 256, 1), nn.ReLU(inplace=True))
        fused = 128 + 256 + 8 * w
        self.head = nn.Sequential(
            nn.Conv1d(fused, 128, 1),
            nn.ReLU(inplace=True),
            nn.Conv1d(128, 128, 1),
            nn.ReLU(inplace=True),
        )
        self.offset = nn.Conv1d(128, num_classes * num_kp * 3, 1)
        self.weight = nn.Conv1d(128, num_classes, 1)
        self.seg = nn.Conv1d(128, 1, 1)
        self.conf = nn.Linear(256 + 8 * w, num_classes * num_kp)

    def forward_votes(
        self, image: torch.Tensor, points: torch.Tensor, cls: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(votes [B,C,K,N,3] m, weights [B,C,N] summing to 1, seg logits [B,N], conf [B,C,K]);
        with ``cls`` [B] only that class's row (C = 1), which is cheaper for training."""
        B, N, _ = points.shape
        x = points.transpose(1, 2) * 10.0  # decimetres: unit-ish scale for the MLP
        loc = self.local(x)
        g = self.glob(loc).amax(2)
        f_rgb = self.rgb(image)
        gf = torch.cat([g, f_rgb], 1)
        h = self.head(torch.cat([loc, gf.unsqueeze(2).expand(-1, -1, N)], 1))
        off = self.offset(h).view(B, self.c, self.k, 3, N)
        seg = self.seg(h).squeeze(1)
        logits = self.weight(h) + F.logsigmoid(seg).unsqueeze(1)
        conf = torch.sigmoid(self.conf(gf)).view(B, self.c, self.k)
        if cls is not None:
            rows = torch.arange(B, device=image.device)
            off, logits, conf = off[rows, cls, None], logits[rows, cls, None], conf[rows, cls, None]
        votes = points.view(B, 1, 1, N, 3) + off.permute(0, 1, 2, 4, 3) * 0.1
        wts = torch.softmax(logits, 2)
        return votes, wts, seg, conf

    def forward(
        self, image: torch.Tensor, points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        votes, wts, _, conf = self.forward_votes(image, points)
        kp = (votes * wts.unsqueeze(2).unsqueeze(-1)).sum(3)
        return kp, conf
