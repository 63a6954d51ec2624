"""``fleet sweep``: the Monte Carlo study of separation (docs/safety.md), one module per concern.

``config`` reads ``[safety.sweep]``; ``draw`` makes each draw's fleet file and its three arms;
``run`` flies one saved file on a Dask worker; ``stats`` the exact intervals and paired costs;
``report`` writes ``summary.json``, ``report.md`` and the plots; ``study`` drives the whole sweep
(:func:`~sitl_bridge.fleet.sweep.study.run_sweep`); ``toml`` the TOML writer every saved fleet
file goes through. Kept empty so ``fleet check`` and the TOML writer import no Dask, numba or
matplotlib.
"""
