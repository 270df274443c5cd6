"""Relighting from the maps (paper §7): drjit kernels (:mod:`.kernels`), the numpy
reference and light models (:mod:`.reference`), and the lobe polynomial the SRBF
kernels evaluate (:mod:`.poly`)."""
from .environment import EnvironmentIntegrals, area_samples, control_environment, dataset_cone, sampled_cone
from .kernels import MODES, Relighter, relight_directional, relight_point, relight_spot
from .poly import LobePolynomial, fit_lobe_polynomial
from .reference import FALLOFFS, control_image, light_vectors, relight_reference, spot_profile

__all__ = ["Relighter", "MODES", "FALLOFFS", "relight_directional", "relight_point", "relight_spot", "relight_reference",
           "spot_profile", "light_vectors", "control_image", "LobePolynomial", "fit_lobe_polynomial", "EnvironmentIntegrals",
           "area_samples", "control_environment", "dataset_cone", "sampled_cone"]
