# The two entry points: `make demo` and `make test`. Each builds the venv on a fresh machine.
VENV    ?= .venv
PYTHON  ?= python3
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed-$(shell cat requirements.txt requirements-dev.txt constraints.txt setup.py | sha1sum | cut -c1-12)

.PHONY: venv demo test lint unit colcon bench clean node-deps

$(STAMP): requirements.txt requirements-dev.txt constraints.txt setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements-dev.txt -c constraints.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

venv: $(STAMP)

# The whole stack over DDS on S1 with the default policy and the adapter (--adapter: the default
# policy ships static, so arl stack leaves the adapter out unless asked; episode outcomes and a summary),
# recorded to bags/demo-<time>; the bag evaluated offline (out/bag_eval/demo-<time>/*.png);
# then one episode rendered to out/demo.gif, and the bag's first episode to out/demo_bag.mp4.
DEMO_RUN := demo-$(shell date -u +%Y%m%d-%H%M%S)
demo: venv
	$(VENV)/bin/arl stack --scenario s1 --episodes 3 --policy default --adapter --run $(DEMO_RUN)
	$(VENV)/bin/arl bag eval bags/$(DEMO_RUN) --policy default
	$(VENV)/bin/arl demo --scenario s1 --policy default --gif out/demo.gif
	$(VENV)/bin/arl bag render bags/$(DEMO_RUN) --out out/demo_bag.mp4

lint: venv
	$(VENV)/bin/ruff check .
	$(PY) -m mypy

unit: venv node-deps
	$(PY) -m pytest -q

# The official MCAP TypeScript reader (@mcap/core) for test/ros/test_mcap_typescript.py, exactly
# as test/mcap_ts/package-lock.json pins it; without npm that test is skipped (it says why).
MCAP_TS := test/mcap_ts
$(MCAP_TS)/node_modules/.installed: $(MCAP_TS)/package.json $(MCAP_TS)/package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
		(cd $(MCAP_TS) && npm ci --no-audit --no-fund --loglevel=error && touch node_modules/.installed) \
		|| echo "npm ci failed in $(MCAP_TS): test/ros/test_mcap_typescript.py will be skipped"; \
	else echo "npm not found: test/ros/test_mcap_typescript.py will be skipped"; fi

node-deps: $(MCAP_TS)/node_modules/.installed

test: lint unit colcon

# What `ros2 run arl_planner <exe>` executes on a full ROS install: install/arl_planner/lib/arl_planner/<exe>.
colcon: venv
	rm -rf build/colcon install log
	. $(VENV)/bin/activate && colcon --log-base log build --base-paths . --build-base build/colcon --install-base install
	test -x install/arl_planner/lib/arl_planner/arl
	test -x install/arl_planner/lib/arl_planner/sim_bridge_node
	test -x install/arl_planner/lib/arl_planner/planner_node
	test -x install/arl_planner/lib/arl_planner/adapter_node
	test -x install/arl_planner/lib/arl_planner/recorder_node
	test -x install/arl_planner/lib/arl_planner/foxglove_node
	test -f install/arl_planner/share/arl_planner/msg_configs/observation.yaml
	@echo "colcon: install/arl_planner/lib/arl_planner holds: $$(ls install/arl_planner/lib/arl_planner | tr '\n' ' ')"

bench: venv
	$(PY) bench/sim.py

clean:
	rm -rf build install log out .pytest_cache .ruff_cache .mypy_cache
