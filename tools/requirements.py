"""Print the requirements of chosen pyproject.toml extras, one per line, for `pip install -r`.

The Makefile installs dependencies this way, before the Rust extension is built, so that pip
never has to build graspsel itself to learn what it needs.

    python tools/requirements.py full          # numpy and the `full` extra
    python tools/requirements.py --all         # numpy and every extra
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def requirements(extras: list[str], *, all_extras: bool = False,
                 pyproject: Path = ROOT / "pyproject.toml") -> list[str]:
    """The project's dependencies and those of ``extras`` (or of every extra), in order,
    each once.

    Args:
        extras: names of ``[project.optional-dependencies]`` tables.
        all_extras: take every extra.
        pyproject: the file to read.

    Raises:
        KeyError: an unknown extra.
    """
    import tomllib

    project = tomllib.loads(pyproject.read_text())["project"]
    table = project.get("optional-dependencies", {})
    names = list(table) if all_extras else extras
    unknown = [e for e in names if e not in table]
    if unknown:
        raise KeyError(f"no extra {', '.join(unknown)} in {pyproject} (have {', '.join(table)})")
    out: list[str] = []
    for req in [*project.get("dependencies", []), *(r for e in names for r in table[e])]:
        if req not in out:
            out.append(req)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("extras", nargs="*", help="extras to include")
    parser.add_argument("--all", action="store_true", help="every extra")
    args = parser.parse_args(argv)
    try:
        print("\n".join(requirements(args.extras, all_extras=args.all)))
    except KeyError as exc:
        print(f"requirements.py: error: {exc.args[0]}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
