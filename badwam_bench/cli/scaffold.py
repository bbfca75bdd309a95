"""``badwam-bench new-defense NAME`` / ``new-detector NAME`` / ``new-attack NAME``: an installable plugin package that passes its own test.

The package is what a plugin author would write by hand: a ``pyproject.toml`` declaring the entry
point, one module with the class, and a test that finds it through the entry point and runs it in
a closed-loop episode through the CLI. The files come from ``string.Template`` (standard library)
templates under ``badwam_bench/templates/plugin``; nothing is written if any check fails.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from importlib.resources import files
from pathlib import Path
from string import Template

from badwam_bench import registry
from badwam_bench.errors import BadInputError
from badwam_bench.paths import check_output_dir

KINDS = {"defense": "Defense", "detector": "Detector", "attack": "Attack"}
OPTIONS = {"defense": "--defense", "detector": "--detectors", "attack": "--attack"}
"""The ``run`` option that selects a plugin of each kind."""
NAME = re.compile(r"^[a-z][a-z0-9]*(-[a-z0-9]+)*$")


RESERVED = ("all", "none", "quick", "full", "smoke")
"""Words the options read as something other than a plugin (``--detectors all|none``, ``--tasks quick``, the suites)."""


def scaffold(kind: str, name: str, out: Path) -> Path:
    """Write the plugin package for a new ``kind`` called ``name`` under ``out``; returns the package folder."""
    if kind not in KINDS:
        raise BadInputError(f"unknown plugin kind {kind!r}; valid: {', '.join(KINDS)}")
    if not NAME.fullmatch(name):
        raise BadInputError(f"plugin name {name!r} must be lower-case letters and digits, words joined by '-' "
                            f"(for example 'median-filter')")
    if name in RESERVED:
        raise BadInputError(f"plugin name {name!r} is a keyword of the options that pick plugins "
                            f"({', '.join(RESERVED)}); pick another name")
    for other in registry.GROUPS:  # submit --name finds an entry by its name alone, so names are unique across kinds
        if name in registry.available(other):
            raise BadInputError(f"{'an' if other == 'attack' else 'a'} {other} named {name!r} is already registered "
                                f"({registry.available(other)[name]}); pick another name")
    module = "badwam_" + name.replace("-", "_")
    target = Path(out) / f"badwam-{name}"
    if target.exists():
        raise BadInputError(f"{target} already exists; remove it or pass another --out")
    check_output_dir(Path(out), "--out")
    Path(out).mkdir(parents=True, exist_ok=True)
    words = {"name": name, "module": module, "cls": "".join(w.title() for w in name.split("-")) + KINDS[kind],
             "kind": kind, "group": registry.GROUPS[kind], "option": OPTIONS[kind]}
    template = files("badwam_bench") / "templates" / "plugin"
    staging = Path(tempfile.mkdtemp(prefix=".badwam-new-", dir=out))
    try:
        layout = {"pyproject.toml": "pyproject.toml.tmpl", "README.md": "README.md.tmpl",
                  f"{module}/__init__.py": f"{kind}.py.tmpl", f"tests/test_{module}.py": f"test_{kind}.py.tmpl"}
        for path, source in layout.items():
            (staging / path).parent.mkdir(parents=True, exist_ok=True)
            (staging / path).write_text(Template((template / source).read_text()).substitute(words))
        umask = os.umask(0)
        os.umask(umask)
        staging.chmod(0o777 & ~umask)  # mkdtemp's folder is private; the package is an ordinary folder
        staging.rename(target)  # the package appears whole or not at all
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target
