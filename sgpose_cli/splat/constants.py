"""Rasterizer constants of diff-surfel-rasterization / gsplat 2DGS
(`cuda_rasterizer/auxiliary.h` and `forward.cu` of hbb1/diff-surfel-rasterization)."""

FILTER_INV_SQUARE = 2.0        # rho2d = 2 |c2d - x|^2: low-pass std sqrt(2)/2 px (auxiliary.h)
FILTER_SIZE = 0.707106         # sqrt(2)/2 px, the low-pass reach per sigma of cutoff
SIGMA_CUTOFF = 3.0             # 3-sigma AABB (compute_aabb, TIGHTBBOX 0)
MAX_ALPHA = 0.99               # alpha = min(0.99, o G)
ALPHA_THRESHOLD = 1.0 / 255.0  # pairs with alpha below this are skipped
T_THRESHOLD = 1e-4             # stop when T (1 - alpha) < 1e-4 (that pair is not added)
NEAR_N = 0.2                   # culling near plane and distortion mapping near (metres)
FAR_N = 100.0                  # distortion mapping far
MEDIAN_T = 0.5                 # median depth: last contributor with incoming T > 0.5
