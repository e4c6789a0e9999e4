"""The differentiable branch: soft D_iso on couplings and its annealed solver (`solver`), and base distances
differentiable in the vertex positions (`paths`)."""

from .solver import (
    Loss,
    SoftMatchResult,
    check_inputs,
    soft_d_iso,
    soft_init,
    soft_match,
    soft_refine,
    soft_v_iso,
    spectral_cost,
    tensor_product,
)

__all__ = ["Loss", "SoftMatchResult", "check_inputs", "soft_d_iso", "soft_init", "soft_match", "soft_refine",
           "soft_v_iso", "spectral_cost", "tensor_product"]
