import gpu
from impostor_clouds.core.model import CloudSettings, SceneSettings


def test_gpu_is_up():
    tex = gpu.types.GPUTexture((4, 4), format="RGBA32F")
    assert tex.width == 4
    assert CloudSettings().validated().impostor_resolution == 64 and SceneSettings().validated().slices == 16
