"""``sasse experiment``: the paper's experiments, the peers, the frontier and the report.

>>> from sasse.experiments import run  # doctest: +SKIP
>>> run("all", "demo", "results")      # doctest: +SKIP

Extending: register ``fn(ctx, out) -> Section`` with :func:`register`; ``ctx`` is a
:class:`Context` (``ctx.descriptors()``, ``ctx.data(n_train=...)``,
``ctx.evaluate_sasse(**params) -> row``, ``ctx.peer_rows()``), ``out`` the folder to
write into.  ``all`` runs every registered experiment.
"""
from sasse.experiments import standard  # noqa: F401  (registers r, k, precision, descriptors, frontier, scaling)
from sasse.experiments import beyond  # noqa: F401  (registers encodings, confidence)
from sasse.experiments import choice  # noqa: F401  (registers select)
from sasse.experiments import latency  # noqa: F401  (registers latency)
from sasse.experiments import refine  # noqa: F401  (registers refine: the landmark map)
from sasse.experiments import user_features  # noqa: F401  (registers user-features: the user's own local features)
from sasse.experiments import realtime  # noqa: F401  (registers realtime: the refined query's latency)
from sasse.experiments import lighting  # noqa: F401  (registers lighting: photometric query variants)
from sasse.experiments import cameras  # noqa: F401  (registers cameras: queries from other cameras)
from sasse.experiments.context import DEFAULT_SASSE, Context, Descriptors, ExperimentError
from sasse.experiments.fit import PowerLaw, fit_power_law
from sasse.experiments.registry import EXPERIMENTS, Experiment, Section, register
from sasse.experiments.runner import DEMO, open_dataset, run, run_context, run_experiment

__all__ = ["EXPERIMENTS", "Experiment", "Section", "register", "Context", "Descriptors", "ExperimentError",
           "DEFAULT_SASSE", "PowerLaw", "fit_power_law", "DEMO", "open_dataset", "run", "run_context", "run_experiment"]
