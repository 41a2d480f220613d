"""What the cloud operators share: the mode they run in and the cloud they act on."""

from ..core.model import CloudError


class ModePoll:
    """``poll()`` for operators that run only in ``poll_modes``; elsewhere the tooltip says which
    mode to switch to."""

    poll_modes = frozenset({"OBJECT"})
    poll_message = "Switch to Object Mode"

    @classmethod
    def poll(cls, context):
        if context.mode not in cls.poll_modes:
            cls.poll_message_set(cls.poll_message)
            return False
        return True


class CameraPoll:
    """``poll()`` for operators that render the scene camera's view: none without a camera."""

    @classmethod
    def poll(cls, context):
        if context.scene is None or context.scene.camera is None:
            cls.poll_message_set("The scene has no camera: add one and make it the active camera")
            return False
        return True


def active_cloud(context):
    """The active object when it is a cloud, else CloudError saying what to select."""
    obj = context.active_object
    if obj is None:
        raise CloudError("there is no active object: select a cloud object")
    if not obj.impostor_cloud.enabled:
        raise CloudError(f"{obj.name!r} is not a cloud: select a cloud, or make this one with Make Cloud")
    return obj
