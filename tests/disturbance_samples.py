"""The disturbance settings the robustness tests switch on together (tests/unit and tests/integration)."""

ALL_ON = dict(wind_mps=6.0, turbulence="moderate", mass_ratio=1.2, thrust_lag_ms=20.0, pos_noise_m=0.01, seed=3)
