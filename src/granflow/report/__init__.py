"""What a person looks at: figures and results/index.html.

Modules:
  figures  a case's profiles and run history, the closure's parity
  page     results/index.html, the page to open first

Import a module itself (`from granflow.report import figures`); the package imports none of them,
so that importing one does not load the others."""

__all__ = ["figures", "page"]
