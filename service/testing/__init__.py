"""Fixtures that the tests and the benchmarks share; never imported by the service itself.

- :mod:`~service.testing.stores`: a fixture model store, one pipeline per pose kind, whose tiny
  ONNX graphs (:mod:`~service.testing.onnx_graphs`) encode a known pose;
- :mod:`~service.testing.server`: a ``sextant serve`` (or any HTTP server) subprocess on a free
  port, ready-waited and stopped;
- :mod:`~service.testing.keypoints`: keypoints with the errors of a keypoint model, for the PnP
  tests and the geometry benchmarks.

The graph builders need the ``onnx`` package of the ``[test]`` extra, which the runtime image does
not install.
"""
