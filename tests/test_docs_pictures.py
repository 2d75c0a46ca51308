"""The pictures in README.md and docs/ come from `make pictures`, and their captions state its facts.

`docs/scripts/dataset_pictures.py` writes the dataset pictures with `docs/pictures.json` (the
facts: the example's ids and rates, the bins, each picture's SHA-256) and rewrites the text
between `<!-- pictures:NAME -->` markers from those facts. These tests fail when a picture was
replaced without the script, a caption was typed over, or a page shows a picture no step of
`make pictures` makes.
"""

import hashlib
import importlib.util
import json
import os
import re

import pytest

from support import ROOT

DOCS = os.path.join(ROOT, "docs")
PAGES = [os.path.join(ROOT, "README.md")] + sorted(
    os.path.join(DOCS, f) for f in os.listdir(DOCS) if f.endswith(".md"))
MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|root|home|opt)/")


def _script():
    spec = importlib.util.spec_from_file_location("dataset_pictures",
                                                  os.path.join(DOCS, "scripts", "dataset_pictures.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _facts() -> dict:
    with open(os.path.join(DOCS, "pictures.json"), encoding="utf-8") as fh:
        return json.load(fh)


def _text(path: str) -> str:
    with open(path, encoding="utf-8") as fh:
        return fh.read()


def test_captions_are_the_facts_of_the_pictures():
    script, facts = _script(), _facts()
    texts = script.caption_texts(facts)
    found = {}
    for page in PAGES:
        for m in script.MARKER.finditer(_text(page)):
            assert m.group("name") in texts, f"{page}: unknown picture marker {m.group('name')}"
            assert m.group("body") == texts[m.group("name")], (
                f"{os.path.relpath(page, ROOT)}: the text under <!-- pictures:{m.group('name')} --> is not what "
                f"make pictures writes from docs/pictures.json; run make pictures")
            found[m.group("name")] = page
    assert set(found) == set(texts), f"markers missing from the pages: {sorted(set(texts) - set(found))}"
    for name, digest in facts["files"].items():
        with open(os.path.join(DOCS, name), "rb") as fh:
            assert hashlib.sha256(fh.read()).hexdigest() == digest, f"docs/{name} is not the one make pictures wrote"


def test_the_example_shows_a_hidden_part():
    a = _facts()["example"]["annotation"]
    assert 0.2 <= a["occlude_rate"] <= _script().MAX_RATE and a["occluded_by"], a


def test_every_picture_shown_is_made_by_make_pictures():
    with open(os.path.join(ROOT, "Makefile"), encoding="utf-8") as fh:
        makefile = fh.read()
    recipe = makefile[makefile.index("\npictures:"):]
    recipe = recipe[:recipe.index("\n\n")]
    made = set(_facts()["files"]) | set(re.findall(r"docs/([\w.-]+\.png)", recipe))
    shown = {}
    for page in PAGES:
        for target in re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", _text(page)):
            shown[os.path.basename(target)] = page
    assert shown, "no pictures found"
    missing = sorted(set(shown) - made)
    assert not missing, f"pictures no step of make pictures makes: {missing}"
    for name in shown:
        assert os.path.exists(os.path.join(DOCS, name)), f"docs/{name} is shown but missing"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: os.path.relpath(p, ROOT))
def test_pages_and_facts_hold_no_machine_paths(page):
    hits = MACHINE_PATH.findall(_text(page))
    assert not hits, f"{page}: machine paths {hits}"
    assert not MACHINE_PATH.search(json.dumps(_facts()))
