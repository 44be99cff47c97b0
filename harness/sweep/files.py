"""What a sweep's output folder holds (``docs/sweeps.md``, "What the folder holds"), named once."""

JOURNAL = "runs.jsonl"      # one line a finished run: what a stopped sweep resumes from
RESULTS_CSV = "results.csv"  # the table
SWEEP_JSON = "sweep.json"    # the sweep's identity (sha256s), counts and summary
PAGE_HTML = "sweep.html"
PAGE_MD = "sweep.md"
RUNS_FOLDER = "runs"         # each run's own folder, for what it writes (kept files, a fault log, an error)
SWEEP_FILES = (JOURNAL, RESULTS_CSV, SWEEP_JSON, PAGE_HTML, PAGE_MD, RUNS_FOLDER)
