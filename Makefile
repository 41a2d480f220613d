# Two supported Blenders, one venv each: 4.5 LTS (bpy 4.5.17, Python 3.11) and the current
# release (bpy 5.3.1, Python 3.13); requirements/bpy-<version>.txt pins each.
VERSIONS := 4.5 5.3
# The demo, the benchmark and the extension build use the current release.
PY := .venv-5.3/bin/python
PYTEST_ARGS ?= -q

.PHONY: venvs test fuzz demo bench bench-full bench-gpu extension clean

venvs:
	@for v in $(VERSIONS); do scripts/bootstrap.sh $$v; done

test: venvs
	@set -e; for v in $(VERSIONS); do \
	  echo "== Blender $$v"; \
	  .venv-$$v/bin/python -m pytest tests $(PYTEST_ARGS); \
	done

# The long random-use run (tests/test_fuzz.py) on the current release: FUZZ_EXAMPLES scenarios of
# 6 frames each (make test runs 100: 55 to 110 s measured on 2 cores; 300 took 282 s, so 2000 about 30 minutes).
FUZZ_EXAMPLES ?= 2000
fuzz: venvs
	IMPOSTOR_CLOUDS_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(PY) -m pytest tests/test_fuzz.py -q -s -o timeout=0

demo: venvs
	$(PY) scripts/make_demo.py --output out/demo

# The installable zip, built and validated by Blender's own extension tool (shipped in the wheel).
BLENDER_EXT := .venv-5.3/lib/python3.13/site-packages/bpy/5.3/scripts/addons_core/bl_pkg/cli/blender_ext.py
EXT_VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)
extension: venvs
	@mkdir -p build
	$(PY) $(BLENDER_EXT) build --source-dir . --output-dir build
	$(PY) $(BLENDER_EXT) validate build/impostor_clouds-$(EXT_VERSION).zip

# The benchmark (docs/benchmarks.md): quick under 10 minutes on 2 cores, full under an hour.
bench: venvs
	$(PY) bench/run.py --plan quick --output bench/results

bench-full: venvs
	$(PY) bench/run.py --plan full --output bench/results

# Optional, on a machine with a GPU (headless EGL picks the vendor's driver): the GPU-bound
# sections only, for absolute frame rates. Nothing else depends on it.
bench-gpu: venvs
	$(PY) bench/run.py --plan full --output bench/results/gpu --only figure5 sweeps --no-cycles --no-eevee

clean:
	rm -rf out build .pytest_pkgroot
