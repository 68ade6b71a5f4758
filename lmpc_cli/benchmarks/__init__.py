"""Studies behind ``lmpc bench`` other than the solver benchmark (:mod:`lmpc_cli.bench`).

- :mod:`.scaling`: ``lmpc bench --scaling``, GFDG's solve time as the basis size s grows
  and dmpc's as its horizon grows, on the paper's circle (``circle.yaml`` here is package
  data: the repository's ``configs/circle.yaml`` and its vehicle file).

The repository's ``benchmarks/`` folder holds further studies run from a checkout
(README, "Benchmarks and studies").
"""
