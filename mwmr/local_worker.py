"""The setup of a local Dask cluster's workers (:func:`mwmr.parallel._local_cluster` imports
it where it starts one: it imports Dask's plugin interface)."""

from __future__ import annotations

import logging
import signal

from distributed.diagnostics.plugin import WorkerPlugin


class LocalWorkerPlugin(WorkerPlugin):
    """Set up each worker of a local cluster (also one restarted after a death) so that a
    study interrupted from the terminal ends with its one line (docs/design.md §5.5).

    Ctrl-C reaches every process of the terminal's group, the workers too: they ignore it,
    and the study's process, which gets it as well, closes the cluster under the running
    tasks. The workers' state machine would log each cancelled task as a warning: that
    logger shows errors only (its errors stay).
    """

    name = "mwmr-local-worker"

    def setup(self, worker: object) -> None:
        """Dask's worker-plugin hook, run in the worker's main thread."""
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        logging.getLogger("distributed.worker.state_machine").setLevel(logging.ERROR)
