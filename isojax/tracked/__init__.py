"""The default method (`MatchConfig()`): hypotheses tracked coarse to fine, refined to vertices, made dense, chosen.

    hypotheses: the paper's stages for M sign patterns at r, carried to r / 2, pruned
    dense:      vertex refinement, trilateration, local ZoomOut (jitted kernels)
    choice:     the evidence of each survivor's dense map and the choice among them (no ground truth)
    method:     the whole method on one screen (`run`)
"""
