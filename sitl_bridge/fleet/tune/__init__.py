"""``fleet tune``: Optuna searches a law's gains on the same Dask engine as ``fleet sweep``.

``space`` holds each law's search space and turns a trial's parameters into a ``[controller]``
fleet-file fragment; ``scenarios`` builds the fixed scenarios every trial flies (the fleet file's
own mission and the sweep's first seeded draws); ``objective`` scores a trial (IAE, separation
and saturation constraints); ``study`` drives the ask-and-tell loop over Dask futures
(:func:`~sitl_bridge.fleet.tune.study.run_tune`); ``report`` writes the fragment, the history and
the Pareto plot; ``cli`` the subcommand. Kept empty so ``fleet`` imports no Optuna to refuse a
bad argument.
"""
