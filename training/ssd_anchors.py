"""SSD anchor boxes as MediaPipe's ``SsdAnchorsCalculator`` makes them (pure numpy).

The Objectron detector is a TF Object Detection API SSD-MobileNetV2 whose TFLite file holds no
anchors: MediaPipe generates them at run time from the options of its graph
(``object_detection_oid_v4_cpu.pbtxt``), which :data:`OIDV4_ANCHORS` repeats. The importer bakes
the result into the ONNX graph as its ``anchors`` output (docs/model-contracts.md, kind ``ssd``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SsdAnchorOptions:
    """The fields of MediaPipe's ``SsdAnchorsCalculatorOptions`` that this model uses."""

    input_size_hw: tuple[int, int]
    min_scale: float
    max_scale: float
    strides: tuple[int, ...]
    aspect_ratios: tuple[float, ...]
    anchor_offset: tuple[float, float] = (0.5, 0.5)  # x, y, in cells
    reduce_boxes_in_lowest_layer: bool = False
    interpolated_scale_aspect_ratio: float = 1.0  # MediaPipe's default; 0 turns it off


OIDV4_ANCHORS = SsdAnchorOptions(
    input_size_hw=(300, 300),
    min_scale=0.2,
    max_scale=0.95,
    strides=(16, 32, 64, 128, 256, 512),
    aspect_ratios=(1.0, 2.0, 0.5, 3.0, 0.3333),
    reduce_boxes_in_lowest_layer=True,
)


def _scale(o: SsdAnchorOptions, layer: int) -> float:
    n = len(o.strides)
    if n == 1:
        return (o.min_scale + o.max_scale) / 2
    return o.min_scale + (o.max_scale - o.min_scale) * layer / (n - 1)


def _layer_shapes(o: SsdAnchorOptions, layer: int) -> list[tuple[float, float]]:
    """(width, height) of the anchors at every cell of one layer, in 0..1 of the input."""
    s = _scale(o, layer)
    if layer == 0 and o.reduce_boxes_in_lowest_layer:
        pairs = [(1.0, 0.1), (2.0, s), (0.5, s)]
    else:
        pairs = [(r, s) for r in o.aspect_ratios]
        if o.interpolated_scale_aspect_ratio > 0:
            nxt = 1.0 if layer == len(o.strides) - 1 else _scale(o, layer + 1)
            pairs.append((o.interpolated_scale_aspect_ratio, math.sqrt(s * nxt)))
    return [(sc * math.sqrt(r), sc / math.sqrt(r)) for r, sc in pairs]


def ssd_anchors(o: SsdAnchorOptions) -> np.ndarray:
    """(A, 4) float32 anchors ``cx, cy, w, h`` in 0..1 of the network input, in the order of
    the model's outputs: layer by layer, then row, column, anchor shape.

    Layers with the same stride are merged, as MediaPipe does (none here).
    """
    h_in, w_in = o.input_size_hw
    rows: list[tuple[float, float, float, float]] = []
    layer = 0
    while layer < len(o.strides):
        shapes: list[tuple[float, float]] = []
        last = layer
        while last < len(o.strides) and o.strides[last] == o.strides[layer]:
            shapes += _layer_shapes(o, last)
            last += 1
        stride = o.strides[layer]
        fh, fw = math.ceil(h_in / stride), math.ceil(w_in / stride)
        for y in range(fh):
            for x in range(fw):
                cx = (x + o.anchor_offset[0]) / fw
                cy = (y + o.anchor_offset[1]) / fh
                rows += [(cx, cy, w, h) for w, h in shapes]
        layer = last
    return np.asarray(rows, dtype=np.float32)
