"""The evaluation of any correspondence method: ground truth, the one scorer, datasets, the honest protocol, peers.

    groundtruth -> metrics (Eq. 3-4, the floor, flips, Princeton) ; datasets + protocol -> evaluation ; peers

Nothing in the method (`isojax.match` and its stages) depends on this package: ``match(ground_truth=...)`` calls
its scorer after the method has finished.
"""
