"""The GDR-Net-style pose network (GDRNPP, Liu et al. 2022; Wang et al. 2021): ROI geometry,
the network, its losses, training and inference. Trained only on exported BOP data."""
