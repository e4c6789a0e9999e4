"""Shapes and their geometry, shared by every method (NumPy/SciPy, float64): the bottom of the package.

    mesh -> geodesics (Dijkstra on the edge graph; geocache on disk) -> sampling (base vertices)
    laplacian (spectra, WKS, curvature) ; orientation (frames at the bases, mirror checks)

Nothing here imports a method, the evaluation or JAX.
"""
