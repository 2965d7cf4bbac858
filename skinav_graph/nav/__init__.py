"""Layer 1, navigation mathematics with no sensor in it: rotations on SO(3) (:mod:`.rotations`), the Earth
(:mod:`.earth`: the local n frame via pymap3d, normal gravity, Earth rate, the reference magnetic field), χ²
quantiles for the gates and verdicts (:mod:`.chi2`), small signal helpers (:mod:`.signals`), and the broadcast GNSS
satellites with the signal path and a single-point solution (:mod:`.satellites`, through pyrtklib5).
"""
