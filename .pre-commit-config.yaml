# Contributors: `pip install pre-commit && pre-commit install` inside the project venv (pip install -e '.[test]').
# Local hooks only: they run the ruff and mypy of that venv, with the configuration in pyproject.toml,
# the same commands as .ci/run; nothing is fetched from the network.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy workbench
        entry: mypy workbench
        language: system
        types: [python]
        pass_filenames: false
