"""Preloaded by the tests' warm Snakemake (:data:`tests.helpers.WARM_PRELOAD`): Snakemake's plugin
registries (executors, storage, reports, loggers, schedulers) are singletons that a run fills by walking
every folder on ``sys.path`` for plugin packages and importing them, when it builds its command line's
parser. Built once here, in the warm process, the registries are filled before any run is forked from
it, and a forked run only registers their options on its own parser (from its own environment, as
before)."""

from snakemake.cli import get_argument_parser

get_argument_parser()
