"""docs/topics.md is generated from the producers' schemas: fail when the two disagree."""

from pathlib import Path

from tools.topics_doc import render

DOC = Path(__file__).resolve().parents[2] / "docs" / "topics.md"


def test_docs_topics_md_matches_the_schemas():
    assert DOC.read_text() == render(), "regenerate: python -m tools.topics_doc > docs/topics.md"


def test_every_field_of_every_topic_has_a_description():
    missing = [line for line in render().splitlines()
               if line.startswith("| `") and line.rstrip().endswith("|  |")]
    assert not missing, missing
