"""MJCF templates and default classes the scene builder starts from (shipped as ``anchorhoi_sim.mjcf``)."""
