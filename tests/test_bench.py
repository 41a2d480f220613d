"""The benchmark in a tiny configuration: what must hold on any machine (no speed is asserted)."""

import math
import os

import numpy as np
import pytest

from impostor_clouds.bench import cycles_reference, metrics, plots, run

OUR_METHODS = ("hierarchical", "flat")


def _finite(value):
    try:
        return math.isfinite(float(value))
    except ValueError:
        return False


def test_image_errors_of_a_known_offset():
    reference = np.zeros((16, 16, 4), np.float32)
    reference[4:12, 4:12] = (0.5, 0.5, 0.5, 0.8)           # 64 covered pixels
    image = reference.copy()
    image[4:12, 4:12, :3] += 0.05
    errors = metrics.image_errors(image, reference)
    assert errors["covered_pixels"] == 64
    assert errors["rel_rmse_covered"] == pytest.approx(0.1, rel=1e-4)
    assert errors["rmse"] == pytest.approx(0.05 * math.sqrt(64 / 256), rel=1e-4)
    assert errors["max_abs"] == pytest.approx(0.05, rel=1e-4)
    assert errors["alpha_rmse"] == pytest.approx(0.0, abs=1e-7)
    assert errors["psnr_db"] == pytest.approx(20 * math.log10(0.5 / errors["rmse"]), rel=1e-5)


def test_seed_noise_recovers_the_noise_of_one_image():
    rng = np.random.default_rng(3)
    clean = np.zeros((64, 64, 4), np.float32)
    clean[..., :3] = 0.2
    clean[..., 3] = 1.0
    first, second = (clean + np.concatenate([rng.normal(0, 0.01, (64, 64, 3)), np.zeros((64, 64, 1))], -1)
                     for _ in range(2))
    _, relative = metrics.seed_noise(first.astype(np.float32), second.astype(np.float32))
    assert relative == pytest.approx(0.01 / 0.2, rel=0.05)


def test_voxelised_spheres_keep_their_mass_and_sum_where_they_overlap():
    positions = np.array([[0.0, 0.0, 0.0], [0.15, 0.0, 0.0]])
    radii = np.array([0.2, 0.2])
    densities = np.array([1.5, 2.5])
    h = 0.02
    grid, origin = cycles_reference.voxelise(positions, radii, densities, h)
    mass = grid.sum() * h ** 3
    assert mass == pytest.approx(np.sum(densities * 4 / 3 * np.pi * radii ** 3), rel=0.01)
    # The voxel at x = 0.075 lies in both spheres: the densities add (Points to Volume would not).
    index = np.round((np.array([0.08, 0.0, 0.0]) - origin) / h).astype(int)
    # (Each sphere is scaled to deposit exactly its mass: 0.12 % off the plain sampled fraction here.)
    assert grid[tuple(index)] == pytest.approx(4.0, rel=0.005)


def test_the_cycles_truth_is_filtered_over_the_pixel_area(tmp_path):
    """volume_scene sets Cycles' pixel filter to BOX 1 px (the pixel's area, what the references'
    n x n box average computes; Blender's default Blackman-Harris at the 0.01 px the benchmark
    had was centre sampling), and a render may set the user's Blackman-Harris 1.5 px instead."""
    from impostor_clouds.bench import configs
    shot = configs.Shot(16, 16)
    job = {"camera": shot.camera_spec(), "lights": shot.light_specs(), "vdb": str(tmp_path / "cloud.vdb"),
           "albedo": [0.9, 0.9, 0.9], "anisotropy": 0.0}
    scene = cycles_reference.volume_scene(job)
    assert (scene.cycles.pixel_filter_type, scene.cycles.filter_width) == ("BOX", pytest.approx(1.0))
    assert cycles_reference.PIXEL_FILTER == ("BOX", 1.0)
    cycles_reference.set_pixel_filter(scene, cycles_reference.USER_PIXEL_FILTER)
    assert (scene.cycles.pixel_filter_type, scene.cycles.filter_width) == ("BLACKMAN_HARRIS", pytest.approx(1.5))
    scene = cycles_reference.volume_scene({**job, "pixel_filter": ["BLACKMAN_HARRIS", 0.01]})
    assert scene.cycles.pixel_filter_type == "BLACKMAN_HARRIS"


def test_references_filtered_like_cycles():
    """metrics.pixel_filtered: BOX 1 px of a 4 x 4 supersampled image is its box average; the
    Blackman-Harris 1.5 px keeps a constant, reaches 1.5 px each side and weighs the centre most."""
    from impostor_clouds.core.supersample import box_downsample
    rng = np.random.default_rng(2)
    image = rng.random((32, 24, 4)).astype(np.float32)
    np.testing.assert_allclose(metrics.pixel_filtered(image, 4, ("BOX", 1.0)), box_downsample(image, 4), atol=1e-6)
    flat = np.ones((64, 64, 1), np.float32)
    assert metrics.pixel_filtered(flat, 4, cycles_reference.USER_PIXEL_FILTER)[8, 8, 0] == pytest.approx(1.0)
    weights = metrics.pixel_filter_weights(16, 4, cycles_reference.USER_PIXEL_FILTER)[8]
    offsets = (np.arange(64) + 0.5) / 4 - 8.5
    assert np.all(weights[np.abs(offsets) > 1.5] == 0) and np.all(weights[np.abs(offsets) < 1.4] > 0)
    assert weights[np.argmin(np.abs(offsets))] == pytest.approx(weights.max())
    assert np.allclose(weights[28:40], weights[28:40][::-1])     # symmetric about the pixel centre (8.5)
    with pytest.raises(ValueError, match="pixel filter"):
        metrics.pixel_filter_weights(4, 2, ("GAUSSIAN", 1.0))


def test_pareto_front():
    points = [(1.0, 0.5), (2.0, 0.6), (3.0, 0.2), (0.5, 0.9), (4.0, 0.2)]
    assert plots.pareto_front(points) == [(0.5, 0.9), (1.0, 0.5), (3.0, 0.2)]


def test_knot_profiles_hold_one_chord_exactly_and_more_knots_misplace_less():
    """bench/knot_profiles.py: every profile holds one constant chord (its medium linear between
    front and back) within the depth grid's resolution; on the tests' cloud the product's 8 knots
    misplace more medium than 16 or than 8 spread over the texel's own [front, back] (measured
    9.3 / 3.1 / 4.7 % at the froxel's width over 1500 lines: bench/results/knot_profiles.md)."""
    from impostor_clouds.bench import knot_profiles
    from impostor_clouds.core.model import Prototype
    from render_inputs import cloud_blocks
    one = Prototype(positions=np.array([[0.1, 0.0, 0.2]]), radii=np.array([0.5]), densities=np.array([2.0]))
    depths = np.linspace(-one.extent, one.extent, knot_profiles.SAMPLES)
    chord, front, back = knot_profiles.exact_profile(one, np.array([0.1, 0.1, 0.0]), np.array([0.0, 0.0, 1.0]),
                                                     depths)
    half = math.sqrt(0.5 ** 2 - 0.1 ** 2)
    assert (front, back) == pytest.approx((0.2 - half, 0.2 + half))
    assert chord[-1] == pytest.approx(2.0 * 2.0 * half)
    rng = np.random.default_rng(0)
    for n in (8, 16):
        for name, profile in knot_profiles.profiles(depths, chord, front, back, one.extent, n).items():
            # The depth grid's 2000 steps: measured at most 0.0032 (CENTROID, its interval's centre from
            # the sampled density where the chord ends between samples), SPAN 0.00035, the others 0.
            assert knot_profiles.bin_error(depths, chord, profile, 0.1, rng) < 0.005, (name, n)
    errors = knot_profiles.measure(cloud_blocks().prototypes[0], 150, (0.231,), rng)
    assert errors[("FIXED", 16, 0.231)] < errors[("SPAN", 8, 0.231)] < errors[("FIXED", 8, 0.231)]
    assert 0.05 < errors[("FIXED", 8, 0.231)] < 0.14   # 9.3 % over 1500 lines; 150 sample that loosely


# Cycles included: make test builds the venv whose Blender renders the .vdb ground truth (about
# 10 s of this test's run on 2 cores, measured with bpy 5.3.1 driving Cycles of 4.5.17).
@pytest.mark.slow   # 14 s measured
def test_tiny_benchmark_writes_complete_tables_and_plots(tmp_path):
    assert os.path.exists(cycles_reference.cycles_python()), \
        f"no {cycles_reference.cycles_python()}: run make venvs (Cycles renders the ground truth there)"
    argv = ["--plan", "tiny", "--output", str(tmp_path / "results"), "--work", str(tmp_path / "work"), "--no-eevee"]
    run.main(argv)
    results = tmp_path / "results"
    for name in ("validation", "voxels", "contenders", "figure5", "sweeps"):
        path = results / f"tiny_{name}.csv"
        header = [line for line in path.read_text().splitlines() if line.startswith("#")]
        for key in ("platform:", "cpu_count:", "blender:", "gpu_renderer:", "cycles_blender:"):
            assert any(line.startswith(f"# {key}") for line in header), (name, key)
        rows = run.read_csv(path)
        assert rows, name
        expected = run.VOXEL_COLUMNS if name == "voxels" else run.COLUMNS
        assert tuple(rows[0].keys()) == tuple(expected)
        if name == "voxels":
            # Measured 0.0303 at the tiny plan's 0.08 voxels; bound: measured x 1.25 + 0.01.
            assert all(_finite(r["alpha_rel_rmse"]) and float(r["alpha_rel_rmse"]) < 0.0303 * 1.25 + 0.01
                       for r in rows)
            continue
        ours = [r for r in rows if r["method"] in OUR_METHODS]
        assert {r["method"] for r in ours} == set(OUR_METHODS), name
        for row in ours:
            for field in ("frame_ms_median", "frame_ms_min", "frame_ms_max", "python_ms_median",
                          "pass_impostor_ms", "pass_light_ms", "pass_gather_ms", "texture_mb", "peak_rss_mb"):
                assert _finite(row[field]), (name, field, row)
            assert float(row["frame_ms_min"]) <= float(row["frame_ms_median"]) <= float(row["frame_ms_max"])
            if row["experiment"] != "growth":
                for field in metrics.ERROR_FIELDS:
                    assert _finite(row["cont_" + field]), (name, field, row)
                    if row["experiment"] in ("validation", "contenders"):
                        assert _finite(row["cyc_" + field]), (name, field, row)
        # Flat and hierarchical of one configuration are measured against the same reference.
        groups = {}
        for row in ours:
            if row["experiment"] != "growth":
                key = (row["experiment"], row["case"], row["width"], row["self_shadowing"], row["slices"])
                groups.setdefault(key, set()).add((row["method"], row["cont_covered_pixels"]))
        assert any(len({m for m, _ in g}) == 2 for g in groups.values()), name
        for group in groups.values():
            assert len({covered for _, covered in group}) == 1, group
    validation = run.read_csv(results / "tiny_validation.csv")
    noise = [r for r in validation if r["method"] == "cycles_ref"]
    assert noise and all(_finite(r["cycles_noise_rel"]) for r in noise)
    # Cycles and the continuous reference see the same cloud: their coverage agrees (alpha RMSE at
    # 4 samples, 32 x 32, Cycles box-filtered over the pixel: measured 0.0437 against the reference
    # through pixel centres, 0.0388 against the pixel-averaged one; bounds: measured x 1.25 + 0.01).
    assert float(noise[0]["cont_alpha_rmse"]) < 0.0437 * 1.25 + 0.01
    averaged = next(r for r in validation if r["method"] == "continuous_ref_averaged")
    assert float(averaged["cyc_alpha_rmse"]) < 0.0388 * 1.25 + 0.01
    # Multiple scattering on and off, each measured against Cycles with volume bounces (which
    # differs from single-scattering Cycles: the bounces add light).
    multiple = {r["multiple_scattering"] for r in validation if r["method"] == "hierarchical"}
    assert multiple == {"0", "1"}
    for row in validation:
        if row["method"] in OUR_METHODS:
            assert all(_finite(row["cycms_" + field]) for field in metrics.ERROR_FIELDS), row
    multi = next(r for r in validation if r["method"] == "cycles_multi")
    assert _finite(multi["cyc_rmse"]) and float(multi["cyc_rmse"]) > 0.0
    methods = {r["method"] for r in run.read_csv(results / "tiny_contenders.csv")}
    assert {"hierarchical_still", "hierarchical_camera_moves", "hierarchical_light_moves"} <= methods
    for plot in ("tiny_pareto_cont.png", "tiny_figure5.png", "tiny_time_vs_n.png"):
        data = (results / plot).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000, plot
