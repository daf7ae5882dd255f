# The two set-up commands of the README: `make demo` (the main job) and `make test` (the suite).
# Both prepare the machine first (scripts/bootstrap.sh), so either works on a fresh clone.
VENV ?= .venv
STAMP := $(VENV)/.celebi-installed

.PHONY: demo test bench

$(STAMP): pyproject.toml scripts/bootstrap.sh
	bash scripts/bootstrap.sh $(VENV)
	touch $@

demo: $(STAMP)
	$(VENV)/bin/celebi-agent demo --out runs/demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -n auto --dist loadfile

bench: $(STAMP)
	$(VENV)/bin/celebi sim bench
