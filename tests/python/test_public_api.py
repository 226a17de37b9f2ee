"""The public Python API is what tests/python/data/public_api.txt lists (public_api.py says
how the listing is made and how to regenerate it on purpose)."""
import difflib
import os

import public_api

LISTING = os.path.join(os.path.dirname(__file__), "data", "public_api.txt")


def test_public_api_is_the_recorded_one():
    with open(LISTING, encoding="utf-8") as f:
        recorded = f.read()
    if not public_api.pictures():  # a build without them: the rest of the listing
        recorded = "".join(line for line in recorded.splitlines(True)
                           if not line.startswith("bfa.viz."))
    now = public_api.text()
    diff = "".join(difflib.unified_diff(recorded.splitlines(True), now.splitlines(True),
                                        "recorded", "now", n=0))
    assert now == recorded, "the public API changed (regenerate the listing if on purpose):\n" + diff
