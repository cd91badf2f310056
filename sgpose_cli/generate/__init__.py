"""Synthetic BOP training data from object Gaussians (no CAD model): scene layouts, one joint
render per image, masks, depth, 2D-3D correspondence maps, the BOP writer and the export."""
