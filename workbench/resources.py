"""Studies and gain sets shipped with the package, addressable by name.

``paper`` names ``studies/paper.toml`` and ``filter-fix`` names ``studies/gains/filter-fix.toml`` in a
checkout and in an installed wheel alike (the folder is installed as ``workbench.studies``).  A name is
looked up only when no file of that path exists, so a relative path always means the working directory.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

STUDY_SUFFIX = ".toml"
GAINS_FOLDER = "gains"
PACKAGE = "workbench.studies"


def studies_dir() -> Path:
    """The folder of the shipped studies: installed package data, else the source tree's ``studies/``.

    Example::

        >>> (studies_dir() / "paper.toml").is_file()
        True
    """
    installed = Path(__file__).resolve().parent / "studies"
    if (installed / f"paper{STUDY_SUFFIX}").is_file():
        return installed
    try:
        located = Path(str(resources.files(PACKAGE)))
    except (ModuleNotFoundError, TypeError):
        located = None
    if located is not None and located.is_dir():
        return located
    return Path(__file__).resolve().parents[1] / "studies"


def _names(folder: Path) -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in folder.glob(f"*{STUDY_SUFFIX}"))) if folder.is_dir() else ()


def study_names() -> tuple[str, ...]:
    """Names of the shipped studies, e.g. ``('paper',)``."""
    return _names(studies_dir())


def gains_names() -> tuple[str, ...]:
    """Names of the shipped gain sets, e.g. ``('filter-fix',)``."""
    return _names(studies_dir() / GAINS_FOLDER)


def _is_name(ref: str | Path) -> bool:
    text = str(ref)
    return "/" not in text and "\\" not in text and text not in ("", ".", "..")


def _lookup(ref: str | Path, folder: Path) -> Path | None:
    path = Path(ref)
    if path.exists() or not _is_name(ref):
        return None
    stem = path.name.removesuffix(STUDY_SUFFIX)
    shipped = folder / f"{stem}{STUDY_SUFFIX}"
    return _readable(shipped) if shipped.is_file() else None


def _readable(path: Path) -> Path:
    """``path`` relative to the working directory when it lies below it (a checkout: the reports then
    cite ``studies/paper.toml``, not this machine's absolute path), else as it is (an installed package)."""
    try:
        return path.relative_to(Path.cwd())
    except ValueError:
        return path


def resolve_study(ref: str | Path) -> Path:
    """``ref`` as a path if such a file exists, else the shipped study of that name, else ``ref`` unchanged.

    Example::

        >>> resolve_study("paper").name
        'paper.toml'
    """
    return _lookup(ref, studies_dir()) or Path(ref)


def resolve_gains(ref: str | Path) -> Path:
    """Like :func:`resolve_study` for gain sets (``studies/gains/NAME.toml``)."""
    return _lookup(ref, studies_dir() / GAINS_FOLDER) or Path(ref)
