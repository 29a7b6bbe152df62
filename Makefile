# The two commands of the README:
#   make book   executes every chapter on the embedded synthetic benchmark and builds book/_build/html
#   make test   runs the test suite (CI calls exactly this)
# Both create .venv from environment.txt when it is missing or older than environment.txt.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SYNTH  ?= data/synth
PRESET := $(if $(filter 1,$(SSPE_QUICK)),tiny,cpu)
SYNTH_DIR := $(SYNTH)/$(PRESET)

.PHONY: all test test-fast book book-student data system clean-book help results results-a results-b results-c results-d results-design results-triplet results-a-long results-visibility results-fields results-sweep check-results bench model

help:
	@echo "make book   - build the book (executes every chapter; SSPE_QUICK=1 for the tiny scale)"
	@echo "make book-student - the book without the exercises' solutions (for a course)"
	@echo "make test   - run the tests"
	@echo "make test-fast - the tests without the slow ones (a book build, trainings, studies)"
	@echo "make data   - generate the synthetic benchmark ($(SYNTH_DIR))"
	@echo "make results - regenerate book/results/ (make results-a, -b, -c, -d, -design, -triplet, -a-long, -visibility, -fields, -sweep: one study)"
	@echo "make check-results - audit every result and model record, re-measure the shipped model, rerun one cell of each study"
	@echo "make model  - retrain the small end-to-end model the chapters load (cpu-e2e recipe, about an hour)"

$(STAMP): environment.txt pyproject.toml
	bash scripts/setup_system.sh
	@if [ ! -x $(PY) ]; then echo "creating $(VENV) with $(PYTHON)"; $(PYTHON) -m venv $(VENV); fi
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r environment.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	$(PY) -c "import sspe, torch; print('sspe', sspe.__version__, 'torch', torch.__version__)"
	touch $(STAMP)

system:
	bash scripts/setup_system.sh

test: $(STAMP)
	$(PY) -m pytest -q tests

# The unit tests without the slow ones (tests/conftest.py: SLOW_MODULES, SLOW_TESTS): a quick check
# while editing. CI runs make test.
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow" tests

data: $(STAMP)
	@if [ -f $(SYNTH_DIR)/.complete ]; then echo "synthetic benchmark present: $(SYNTH_DIR)"; \
	else $(PY) data_scripts/make_synthetic.py --preset $(PRESET) --out $(SYNTH_DIR); fi

book: $(STAMP) data
	SSPE_DATA=$(abspath $(SYNTH_DIR)) $(PY) scripts/build_book.py

# The book without the exercises' solutions, for a course (HTML in book/_build/student/_build/html).
book-student: $(STAMP) data
	SSPE_DATA=$(abspath $(SYNTH_DIR)) $(PY) scripts/student_book.py

# Regenerate the result files under book/results/ (SSPE_QUICK=1: the seconds-long quick scale).
RESULTS_FLAGS := $(if $(filter 1,$(SSPE_QUICK)),--quick,)
results: $(STAMP) data
	$(PY) -m sspe.experiments all --data $(SYNTH_DIR) --out book/results $(RESULTS_FLAGS) --workers 2
	$(if $(RESULTS_FLAGS),,$(MAKE) results-a-long)
	$(if $(RESULTS_FLAGS),,$(MAKE) results-visibility)
	$(if $(RESULTS_FLAGS),,$(MAKE) results-fields)

results-a results-b results-c results-d results-design results-triplet: results-%: $(STAMP) data
	$(PY) -m sspe.experiments $* --data $(SYNTH_DIR) --out book/results $(RESULTS_FLAGS) --workers 2

# Study A's long subset: m = 64 and 4x the steps on 2 objects x 3 seeds (sspe.scale.studies "cpu-long").
results-a-long: $(STAMP) data
	$(PY) -m sspe.experiments a --scale cpu-long --data $(SYNTH_DIR) --out book/results --workers 2

# Every method's errors by visible fraction, from the committed Study A files (seconds).
results-visibility: $(STAMP)
	$(PY) -m sspe.experiments.visibility --results book/results/study_a/cpu --split test_lmo --out book/results/visibility/study_a_cpu_test_lmo.json

# The shipped model's direction vectors against the simulator's, and the simulator fitted to them (minutes).
results-fields: $(STAMP)
	$(MAKE) data SSPE_QUICK=0
	$(PY) -m sspe.experiments.field_stats --model $(MODEL) --data $(SYNTH)/cpu --splits test_lm,test_lmo --threads 1 \
		--out book/results/field_stats/holepuncher_SSPE-ours.json

# The field-quality sweep: Study A on four objects x 3 seeds at each level of the fields other than
# pvnet-like (Study A's own; sspe.scale.studies.SWEEP_LEVELS); hours per level, resumable cell by cell.
SWEEP_SCALES := fields-0 fields-0.5 fields-1.5 fields-2
results-sweep: $(STAMP) data
	for s in $(SWEEP_SCALES); do $(PY) -m sspe.experiments a --scale $$s --data $(SYNTH_DIR) --out book/results --workers 2 || exit 1; done

# Audit what every file under book/results and book/models records (commands, commits, flags; the
# listed exceptions say why), measure the shipped models again on the benchmarks their records name,
# and rerun one committed cell of each study from its recorded command; each compared exactly.
check-results: $(STAMP)
	$(MAKE) data SSPE_QUICK=0
	$(MAKE) data SSPE_QUICK=1
	$(PY) -m sspe.experiments.check --results book/results --repo .

# The small end-to-end model of the chapters: SSPE-ours on holepuncher with the cpu-e2e recipe
# (sspe.config), trained on the cpu-scale benchmark whatever SSPE_QUICK says; resumable.
# sspe.export then writes the half-precision weights and their record (metrics, provenance, curve).
MODEL_RUN := runs/model/holepuncher
MODEL     := book/models/holepuncher_SSPE-ours.pt
model: $(STAMP)
	$(MAKE) data SSPE_QUICK=0
	$(MAKE) data SSPE_QUICK=1
	$(PY) -m sspe.train --preset cpu-e2e --variant SSPE-ours --object holepuncher --data $(SYNTH)/cpu \
		--out $(MODEL_RUN) --seed 0 --threads 2 --resume
	$(PY) -m sspe.export --checkpoint $(MODEL_RUN)/last.pt --out $(MODEL) --data $(SYNTH)/cpu \
		--check-data $(SYNTH)/tiny --set train.first_pass_size=[256,256] --set train.first_pass_near=0.5 \
		--set train.first_pass_candidates=3

# The benchmarks the book reads (run them on a quiet machine): the model's speed (chapter 9) and a
# training step of each CPU preset (chapter 6; on the cpu benchmark).
bench: $(STAMP)
	$(PY) -m sspe.bench model --out book/results/bench/model.json
	$(PY) -m sspe.bench train --data $(SYNTH)/cpu --out book/results/bench/train.json

clean-book:
	rm -rf book/_build
