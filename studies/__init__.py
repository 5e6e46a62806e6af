"""Scientific studies: each writes docs/results/<name>.md (`python -m studies.<name>`)."""
