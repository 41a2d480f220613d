"""The add-on's user interface: the 3D viewport's "Clouds" sidebar tab and the preferences."""

from . import panels, preferences

CLASSES = (*preferences.CLASSES, *panels.CLASSES)
