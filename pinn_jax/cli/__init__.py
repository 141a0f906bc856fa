"""The command-line layer: the config schema and its typed values (``config``: config ->
``Experiment`` / ``TrainRun`` in one pass, each check where its object is built), the
experiment-setup helper (``setup``: the PINN and the controllers of an experiment), what a
results file records of its run (``provenance``), Hydra run directories (``runs``) and the
entry points (``train``, ``mpc``, ``evaluate``, ``scenarios``, ``tune``).

Hydra, OmegaConf and argparse are imported here and in the launchers
(``python -m pinn_jax.train`` / ``pinn_jax.mpc`` / ``pinn_jax.evaluate``) only; the library
modules know nothing of configs or files of runs.
"""
