"""The add-on's user interface: the 3D viewport's "Clouds" sidebar tab and the preferences."""

from . import panels, preferences, render_panel

CLASSES = (*preferences.CLASSES, *panels.CLASSES, *render_panel.CLASSES)
