"""Running pyceres the same way everywhere: progress bar, clean Ctrl-C, clear failures."""

from __future__ import annotations

import signal

import numpy as np
import pyceres

from usdjaw.errors import FitError

__all__ = ["OriginPrior", "SolverProgress", "run_solver"]


class SolverProgress(pyceres.IterationCallback):
    """Advances a tqdm bar per iteration and aborts the solve after a Ctrl-C."""

    def __init__(self, progress=None):
        pyceres.IterationCallback.__init__(self)
        self.interrupted = False
        self._progress = progress

    def __call__(self, summary):
        if self._progress is not None:
            self._progress.update(1)
            self._progress.set_postfix(cost=f"{summary.cost:.4g}")
        if self.interrupted:
            return pyceres.CallbackReturnType.SOLVER_ABORT
        return pyceres.CallbackReturnType.SOLVER_CONTINUE


def run_solver(problem: pyceres.Problem, options: pyceres.SolverOptions, what: str, progress: bool = False
               ) -> pyceres.SolverSummary:
    """Solve ``problem``; Ctrl-C stops Ceres at the next iteration instead of killing the process.

    Python's own SIGINT handling cannot run while Ceres holds the thread, so a
    handler sets a flag the iteration callback turns into ``SOLVER_ABORT``.

    Raises
    ------
    KeyboardInterrupt
        After a Ctrl-C, once the solver has stopped.
    FitError
        When Ceres reports no usable solution.
    """
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=options.max_num_iterations, desc=what, unit="it", leave=False, disable=None)
    callback = SolverProgress(bar)
    options.callbacks = [callback]

    def on_sigint(signum, frame):
        callback.interrupted = True

    try:
        previous = signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread: leave Ctrl-C handling alone
        previous = None
    summary = pyceres.SolverSummary()
    try:
        pyceres.solve(options, problem, summary)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        if bar is not None:
            bar.close()
    if callback.interrupted:
        raise KeyboardInterrupt(f"{what} interrupted")
    if not summary.IsSolutionUsable():
        raise FitError(f"{what} failed: {summary.message}")
    return summary


class OriginPrior(pyceres.CostFunction):
    """``sqrt(lambda) (o_init - o)``; with SoftLOneLoss(sqrt(lambda)) it is lambda soft-L1 (Eq. 7)."""

    def __init__(self, origin_init: np.ndarray, weight: float):
        pyceres.CostFunction.__init__(self)
        self._init = origin_init
        self._scale = np.sqrt(weight)
        self.set_num_residuals(3)
        self.set_parameter_block_sizes([3])

    def Evaluate(self, parameters, residuals, jacobians):
        residuals[:] = self._scale * (self._init - parameters[0])
        if jacobians is not None and jacobians[0] is not None:
            jacobians[0][:] = (-self._scale * np.eye(3)).ravel()
        return True
