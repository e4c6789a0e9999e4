"""The paper's kernels (Sec. 4-5), jit-compiled JAX written for one padded pair, used by both methods.

    embedding -> signflip -> assignment (Hungarian) -> greedy, with cost (D_iso, v_iso: Eq. 1-2)
    batch: padding at the NumPy/JAX boundary, the fused spectral and refine stages, and the one stage sequence
           spectral -> Hungarian -> greedy (`run_stages`)

Each kernel is pure, masked and vmappable over padded pairs; nothing here knows which method calls it.
"""
