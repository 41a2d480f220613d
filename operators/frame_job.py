"""Work done frame by frame (Render Cloud Animation, Bake to Volume): modal in a window, one
frame per timer tick, with the window manager's progress bar, a progress line on the command
line, and Esc cancelling after the frame in progress (each frame's files are written
atomically, so every frame already written stays whole). Without a window (background mode,
scripts) the job runs to the end at once. ``status`` keeps how far the last job got, for the panel.
"""

import time

import bpy

from ..core.model import CloudError

# The last job's state, shown in the Render panel: label, done, total, state ("running",
# "finished", "cancelled", "failed"), message.
status = {}
TICK_SECONDS = 0.01  # the timer only hands control back between frames


def interactive(context):
    """Whether the job can run modally: a window to take events, outside background mode."""
    return context.window is not None and not bpy.app.background


class FrameJob:
    """Mixin for an Operator. A subclass gives ``job_label``, ``job_start(context) -> frames``,
    ``job_frame(context, frame)`` (one frame's work; CloudError stops the job) and
    ``job_end(context, done_frames, cancelled) -> message``."""

    job_label = "Frames"
    _timer = None

    def run_job(self, context):
        """Start the job (call from execute); returns the operator's result set."""
        try:
            self._frames = list(self.job_start(context))
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self._done, self._cancel, self._failure, self._started = [], False, None, time.perf_counter()
        self._set_status("running")
        context.window_manager.progress_begin(0, max(1, len(self._frames)))
        if not interactive(context):
            while self._next(context):
                pass
            return self._end(context)
        context.window_manager.modal_handler_add(self)
        self._timer = context.window_manager.event_timer_add(TICK_SECONDS, window=context.window)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            # Esc is read between frames: the frame in progress was finished and written.
            self._cancel = True
        if self._cancel:
            return self._end(context)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        return {"RUNNING_MODAL"} if self._next(context) else self._end(context)

    def _next(self, context):
        """Do the next frame; False when there is none left (or it failed)."""
        if self._cancel or len(self._done) >= len(self._frames):
            return False
        frame = self._frames[len(self._done)]
        start = time.perf_counter()
        try:
            self.job_frame(context, frame)
        except CloudError as error:
            self._failure = str(error)
            return False
        self._done.append(frame)
        done, total = len(self._done), len(self._frames)
        context.window_manager.progress_update(done)
        mean = (time.perf_counter() - self._started) / done
        print(f"{self.job_label}: frame {frame} ({done}/{total}) {time.perf_counter() - start:.2f} s, "
              f"ETA {(total - done) * mean:.1f} s", flush=True)
        self._set_status("running")
        return True

    def _end(self, context):
        window_manager = context.window_manager
        if self._timer is not None:
            window_manager.event_timer_remove(self._timer)
            self._timer = None
        window_manager.progress_end()
        failure = self._failure
        cancelled = self._cancel and len(self._done) < len(self._frames)
        message = self.job_end(context, list(self._done), cancelled or failure is not None)
        if failure is not None:
            self._set_status("failed", f"{failure} ({message})")
            self.report({"ERROR"}, f"{failure} ({message})")
            return {"CANCELLED"}
        self._set_status("cancelled" if cancelled else "finished", message)
        self.report({"WARNING"} if cancelled else {"INFO"}, message)
        return {"CANCELLED"} if cancelled else {"FINISHED"}

    def cancel(self, context):
        # Blender ends a modal operator this way when its window closes or a file is loaded.
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        self._set_status("cancelled", "stopped by Blender (file loaded or window closed)")

    def _set_status(self, state, message=""):
        status.clear()
        status.update(label=self.job_label, done=len(self._done), total=len(self._frames), state=state,
                      message=message)


def status_line():
    """One line for the panel about the last job, or "" when none ran."""
    if not status:
        return ""
    text = f"{status['label']}: {status['done']}/{status['total']} frames, {status['state']}"
    return f"{text}: {status['message']}" if status["message"] else text
