# facecap: two commands on a fresh machine.
#   make demo   - create .venv (once), play the bundled sample through the node graph, write out/
#   make test   - create .venv (once), run the whole test suite
PYTHON   ?= python3
VENV     := .venv
PY       := $(VENV)/bin/python
PACKAGES := facecap_common facecap_sim facecap_tracker facecap_geometry facecap_animator facecap_bringup
STAMP    := $(VENV)/.facecap-installed
# Everything that changes what the venv must contain.
DEPS     := requirements/requirements.txt requirements/constraints.txt \
            $(foreach p,$(PACKAGES),src/$(p)/setup.py)
PYTEST_ARGS ?=

GLTF_VALIDATOR := tools/gltf-validator/node_modules/gltf-validator/package.json
# Debian's chromium for the facecap label browser tests (Playwright drives it; its own browser
# download cannot be reached). Installed with apt when missing; the stamp keeps it quiet after.
CHROMIUM_STAMP := $(VENV)/.chromium-installed

.PHONY: venv demo test bench sample clean gltf-validator chromium

venv: $(STAMP)

$(STAMP): $(DEPS)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check \
	    -r requirements/requirements.txt -c requirements/constraints.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation \
	    $(foreach p,$(PACKAGES),-e src/$(p))
	@# ament_python puts console scripts in lib/<pkg>/ (for `ros2 run`); link them onto the PATH
	for f in $(VENV)/lib/facecap_*/*; do ln -sf "$$(realpath $$f)" $(VENV)/bin/; done
	@# the tracker's compiled search: compile once into numba's cache (~35 s on 2 cores), not on a first frame
	$(PY) -m facecap_tracker.search_kernel
	touch $@

demo: $(STAMP)
	@# out/ is make demo's own (git-ignored) folder: a second run replaces it
	$(VENV)/bin/facecap demo --out out --force

test: $(STAMP) $(GLTF_VALIDATOR) $(CHROMIUM_STAMP)
	$(PY) -m pytest tests $(PYTEST_ARGS)

# The Khronos glTF validator (npm, pinned by its package-lock.json) for tests/test_gltf_validator.py
gltf-validator: $(GLTF_VALIDATOR)

$(GLTF_VALIDATOR): tools/gltf-validator/package.json tools/gltf-validator/package-lock.json
	npm ci --prefix tools/gltf-validator --no-audit --no-fund
	touch $@

chromium: $(CHROMIUM_STAMP)

$(CHROMIUM_STAMP): | $(STAMP)
	@command -v chromium >/dev/null || { echo "installing Debian's chromium (browser tests)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
	    >/dev/null; }
	@command -v chromium >/dev/null || { echo "chromium is missing: apt-get install chromium"; \
	    exit 1; }
	@touch $@

bench: $(STAMP)
	$(PY) bench/frame_hop.py

# Regenerate bags/sample.mcap (carrying its session) and bags/sample.session.yaml from the
# synthetic rig (deterministic for the seed).
# CDR padding makes bag bytes differ between identical renders: replace only on new content.
sample: $(STAMP)
	$(VENV)/bin/facecap sim --preset sample --out out/sample-sim --bag out/sample-sim/sample.mcap \
	    --force
	cp out/sample-sim/sample.session.yaml bags/sample.session.yaml
	@if [ -f bags/sample.mcap ] && $(PY) -m facecap_common.bag.compare \
	    out/sample-sim/sample.mcap bags/sample.mcap; then echo "bags/sample.mcap: unchanged"; \
	else cp out/sample-sim/sample.mcap bags/sample.mcap && echo "bags/sample.mcap: updated"; fi

clean:
	rm -rf out ros_ws/build ros_ws/install ros_ws/log
