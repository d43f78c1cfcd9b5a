"""The study's sampled controller as a self-contained C99 library, and its software-in-the-loop check.

``export(study, out)`` (:mod:`workbench.export.use_case`) writes the folder; ``load_exported(folder)``
(:mod:`workbench.export.compiled`) compiles and loads it for Python.  Docs: docs/export.md.
"""
