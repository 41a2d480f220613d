"""The add-on's operators (``impostor_clouds.*``), one file per operator."""

from . import apply_look, bake_volume, export_particles, make_cloud, refresh_cloud, remove_cloud, render_animation, render_image

CLASSES = (
    *make_cloud.CLASSES,
    *remove_cloud.CLASSES,
    *refresh_cloud.CLASSES,
    *export_particles.CLASSES,
    *render_animation.CLASSES,
    *render_image.CLASSES,
    *bake_volume.CLASSES,
    *apply_look.CLASSES,
)
