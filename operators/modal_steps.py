"""Long operator work in steps: a modal operator runs a step generator on a window timer, shows
its progress (the window manager's progress bar and a line on the command line), and Esc
cancels it, undoing what it had done. Without a window (background, scripts) the steps run at once."""

import sys
import time

import bpy

from ..core.model import CloudError

# Work per timer tick: the interface answers (and Esc is seen) at least this often.
TICK_SECONDS = 0.05


class StepJob:
    """``steps``: a generator yielding its progress (0 to 1); ``undo()`` puts back what it changed."""

    def __init__(self, label, steps, undo=lambda: None):
        self.label, self.steps, self.undo = label, steps, undo
        self.progress, self.done = 0.0, False

    def run_for(self, seconds):
        """Run steps for about ``seconds`` (at least one); True when the work is done. A CloudError
        from a step undoes what was done and propagates."""
        end = time.perf_counter() + seconds
        try:
            while not self.done:
                try:
                    self.progress = float(next(self.steps))
                except StopIteration:
                    self.done, self.progress = True, 1.0
                self._print()
                if time.perf_counter() >= end:
                    break
        except CloudError:
            self.cancel()
            raise
        if self.done:
            sys.stdout.write("\n")
        return self.done

    def cancel(self):
        self.steps.close()
        self.undo()

    def _print(self):
        sys.stdout.write(f"\r{self.label}: {100.0 * self.progress:3.0f} %")
        sys.stdout.flush()


def run_job(operator, context, make_job, finished):
    """An operator's execute: ``make_job(operator, context)`` -> StepJob, run on a window timer
    (``modal_step`` takes the events), or at once without a window; ``finished(operator, context,
    job)`` reports the result. Plain functions, so a test may pass any object with ``report``."""
    try:
        job = make_job(operator, context)
    except CloudError as error:
        operator.report({"ERROR"}, str(error))
        return {"CANCELLED"}
    window = getattr(context, "window", None)
    if window is None or bpy.app.background:
        try:
            job.run_for(float("inf"))
        except CloudError as error:
            operator.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        return finished(operator, context, job)
    window_manager = context.window_manager
    operator._job = job
    window_manager.progress_begin(0, 100)
    operator._timer = window_manager.event_timer_add(0.01, window=window)
    window_manager.modal_handler_add(operator)
    return {"RUNNING_MODAL"}


def _stop(operator, context):
    window_manager = context.window_manager
    if getattr(operator, "_timer", None) is not None:
        window_manager.event_timer_remove(operator._timer)
        operator._timer = None
    window_manager.progress_end()


def modal_step(operator, context, event, finished):
    """An operator's modal: Esc cancels (undoing the job), a timer event runs about TICK_SECONDS
    of it and moves the progress bar."""
    job = operator._job
    if event.type == "ESC":
        job.cancel()
        _stop(operator, context)
        sys.stdout.write("\n")
        operator.report({"WARNING"}, f"{job.label}: cancelled, nothing changed")
        return {"CANCELLED"}
    if event.type != "TIMER":
        return {"PASS_THROUGH"}
    try:
        done = job.run_for(TICK_SECONDS)
    except CloudError as error:
        _stop(operator, context)
        operator.report({"ERROR"}, str(error))
        return {"CANCELLED"}
    context.window_manager.progress_update(int(100 * job.progress))
    if not done:
        return {"RUNNING_MODAL"}
    _stop(operator, context)
    return finished(operator, context, job)


def invoke_checked(operator, context, event, check, title):
    """An operator's invoke: ``check()`` the budget first; over it (a CloudError that names
    ``allow_large=True``) ask before building, with ``allow_large`` then set; any other
    CloudError is reported and cancels."""
    try:
        check()
    except CloudError as error:
        if "allow_large=True" not in str(error):
            operator.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        operator.allow_large = True
        return context.window_manager.invoke_confirm(operator, event, title=title,
                                                     message=str(error).split(": raise")[0].split(": lower")[0],
                                                     confirm_text="Build Anyway", icon="WARNING")
    return operator.execute(context)
