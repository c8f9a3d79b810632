# Every install step of the project lives here; the README's two commands call it.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
MEDIAPIPE := mediapipe==0.10.21

.PHONY: install demo test bench clean

$(STAMP): pyproject.toml Makefile
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade "pip==25.3"
	$(PY) -m pip install -q -e ".[test]"
	# mediapipe's declared requirements would replace opencv-python-headless and numpy 2;
	# the pose solution needs none of them (DESIGN.md), so it goes in without them.
	$(PY) -m pip install -q --no-deps $(MEDIAPIPE)
	touch $(STAMP)

install: $(STAMP)

demo: install
	$(VENV)/bin/physcap character

test: install
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV)
