"""Scientific studies: each reads results folders and writes its own page under
docs/results/ (or prints its tables), run from the repository root with
`python -m studies.<name>` (for example `.venv/bin/python -m studies.study_report`).
They import the library (granflow), never tests/.
"""
