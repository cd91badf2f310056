"""2D Gaussian surfels: the differentiable rasterizer (reference and fast path), PLY I/O.

Entry point: `rasterize_surfels(...)` in `rasterize.py` (tensors in, a dict of maps out);
forward-only: `forward.render_forward` (one object at many poses), `instances.render_instances`
(several instances in one pass).
"""
