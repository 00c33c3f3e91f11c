# swarmlight: the two quick-start commands, `make run` and `make test`, set themselves up.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# `make run`: the closed loop on the simulated arena for DURATION simulated seconds (0 = until Ctrl-C)
ROBOTS ?= 8
DURATION ?= 30

.PHONY: setup system-deps node-deps foxglove-schemas run test clean firmware flash pi-check

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: setup
	$(BIN)/swarmlight up --sim --robots $(ROBOTS) $(if $(filter-out 0,$(DURATION)),--duration $(DURATION)) \
		--summary recordings/summary.json

# what the tests need beyond Python (Xvfb, chromium, the AVR toolchain, simavr), from Debian's packages when missing
system-deps:
	bash tools/system-deps.sh

# the Foxglove client the view's test connects with (@foxglove/ws-protocol) and Foxglove's JSON Schemas
# (@foxglove/schemas), from the npm registry when missing
FOX_CLIENT := tools/foxglove-client
node-deps: $(FOX_CLIENT)/node_modules/.package-lock.json

$(FOX_CLIENT)/node_modules/.package-lock.json: $(FOX_CLIENT)/package-lock.json
	npm ci --prefix $(FOX_CLIENT) --no-audit --no-fund

# the Foxglove schemas the export and the live Foxglove server declare (schemas/foxglove/), written from the
# package's own (@foxglove/schemas); tests/test_foxglove_schemas.py fails while they differ
foxglove-schemas: node-deps
	node $(FOX_CLIENT)/schemas.js --write schemas/foxglove CompressedImage ImageAnnotations SceneUpdate

# ruff over the whole tree ([tool.ruff] in pyproject.toml) and the layer rule (import-linter's contracts in
# pyproject.toml: a wrong-way import fails the run), then the suite in two passes: everything lockstep on two workers
# side by side (a file's tests stay together: its module fixtures run once), then the tests paced by the wall clock
# alone, one at a time; all four always run, and any one failing fails the target
TEST_WORKERS ?= 2
test: setup system-deps node-deps
	$(BIN)/ruff check .; l=$$?; \
	$(BIN)/lint-imports; i=$$?; \
	$(BIN)/python -m pytest -q -m "not realtime" -n $(TEST_WORKERS) --dist loadfile --durations=15; a=$$?; \
	$(BIN)/python -m pytest -q -m realtime; b=$$?; \
	echo "make test: ruff exit $$l, import contracts exit $$i, lockstep pass exit $$a, real-time pass exit $$b"; \
	test $$l -eq 0 -a $$i -eq 0 -a $$a -eq 0 -a $$b -eq 0

# the robot firmware (firmware/README.md): the ELFs and .hex, the simavr shim; prints flash and RAM use
firmware: setup
	$(MAKE) -C firmware PYTHON=$(abspath $(BIN)/python) $(if $(CONFIG),CONFIG=$(abspath $(CONFIG)))

flash: firmware
	$(MAKE) -C firmware flash

# the Pi's half on a Pi's own system: an arm64 Debian 12 root (debootstrap, qemu-user-static), the project installed
# in it by its own `make setup`, `up --role pi` inside beside `up --role pc` here (docs/pi.md); PI_SECURE=1: on TLS
pi-check: setup
	bash tools/pi-check.sh

# build/pi-root is kept (minutes to make again; `rm -rf` it by hand once no pi-check runs: its mounts are then gone)
clean:
	rm -rf $(VENV) *.egg-info firmware/build
	find build -mindepth 1 -maxdepth 1 ! -name pi-root -exec rm -rf {} + 2>/dev/null || true
