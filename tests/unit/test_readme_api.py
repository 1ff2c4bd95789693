"""The README's API reference names every public name of hevoc and hevoc.ocp."""

import pathlib
import re

import hevoc
import hevoc.ocp

README = pathlib.Path(__file__).resolve().parents[2] / "README.md"


def _reference() -> str:
    text = README.read_text(encoding="utf-8")
    start = text.index("## API reference")
    return text[start:text.index("\n## ", start + 1)]


def test_every_public_name_is_in_the_api_reference():
    ref = _reference()
    missing = [f"{mod.__name__}.{name}" for mod in (hevoc, hevoc.ocp) for name in mod.__all__
               if not re.search(rf"`{re.escape(mod.__name__)}\.{re.escape(name)}\b", ref)]
    assert not missing, f"README's API reference lacks {missing}"


def test_the_reference_names_nothing_that_does_not_exist():
    ref = _reference()
    for dotted in set(re.findall(r"`(hevoc(?:\.[A-Za-z_]\w*)+)", ref)):
        obj = hevoc
        for part in dotted.split(".")[1:]:
            assert hasattr(obj, part), f"README names {dotted}, which does not exist"
            obj = getattr(obj, part)
