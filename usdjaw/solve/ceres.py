"""Running pyceres the same way everywhere: progress, clean Ctrl-C, clear failures."""

from __future__ import annotations

import numpy as np
import pyceres

from usdjaw.errors import FitError
from usdjaw.progress import Progress, Task, as_progress

__all__ = ["OriginPrior", "SolverProgress", "run_solver"]


class SolverProgress(pyceres.IterationCallback):
    """Reports each iteration to a task and aborts the solve on a Ctrl-C or a cancel.

    While Ceres holds the thread, Python's default SIGINT handler can only
    raise its KeyboardInterrupt inside this callback; letting it escape into
    C++ would tear the solver down, so it is caught here and turned into
    ``SOLVER_ABORT``. No signal handler is installed: the library leaves
    signals to the application.
    """

    def __init__(self, task: Task | None = None):
        pyceres.IterationCallback.__init__(self)
        self.interrupted = False
        self._task = task

    def __call__(self, summary):
        try:
            if self._task is not None:
                self._task.advance(1, status=f"cost={summary.cost:.4g}")
        except KeyboardInterrupt:
            self.interrupted = True
        if self.interrupted:
            return pyceres.CallbackReturnType.SOLVER_ABORT
        return pyceres.CallbackReturnType.SOLVER_CONTINUE


def run_solver(problem: pyceres.Problem, options: pyceres.SolverOptions, what: str,
               progress: Progress | None = None) -> pyceres.SolverSummary:
    """Solve ``problem``; a Ctrl-C or a cancelled ``progress`` stops Ceres at the next iteration.

    Raises
    ------
    KeyboardInterrupt
        After a Ctrl-C or a cancel, once the solver has stopped.
    FitError
        When Ceres reports no usable solution.
    """
    listener = as_progress(progress)
    summary = pyceres.SolverSummary()
    with listener.task(what, total=options.max_num_iterations, unit="it") as task:
        callback = SolverProgress(task)
        options.callbacks = [callback]
        try:
            pyceres.solve(options, problem, summary)
        except KeyboardInterrupt:
            # A SIGINT that arrived between iterations surfaces once Ceres returns.
            callback.interrupted = True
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
