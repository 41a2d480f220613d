# Two supported Blenders, one venv each (bpy wheels on Python 3.11).
VERSIONS := 4.5 5.0
# The demo, the benchmark and the extension build use the newest.
PY := .venv-5.0/bin/python
PYTEST_ARGS ?= -q

.PHONY: venvs test demo bench bench-full extension clean

venvs:
	@for v in $(VERSIONS); do scripts/bootstrap.sh $$v; done

test: venvs
	@set -e; for v in $(VERSIONS); do \
	  echo "== Blender $$v"; \
	  .venv-$$v/bin/python -m pytest tests $(PYTEST_ARGS); \
	done

demo: venvs
	$(PY) scripts/make_demo.py --output out/demo

clean:
	rm -rf out build .pytest_pkgroot
