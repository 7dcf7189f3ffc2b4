"""benchmarks/_results.py: a benchmark's section goes to its page, its key figures to the index's entry."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
from benchmarks import _results  # noqa: E402


def test_a_section_goes_to_its_page_and_its_entry_to_the_index(tmp_path):
    index = tmp_path / "RESULTS.md"
    _results.write_section("Env speed", "python x.py", "| a | b |", index, page="env_speed", summary="167 steps/s")
    page = tmp_path / "results" / "env_speed.md"
    assert "## Env speed\n\nReproduce: `python x.py`" in page.read_text() and "| a | b |" in page.read_text()
    text = index.read_text()
    assert "- [Env speed](results/env_speed.md#env-speed): 167 steps/s (commit " in text
    assert "| a | b |" not in text  # the figures' table stays on the page


def test_a_rerun_replaces_both_and_keeps_the_notes_by_hand(tmp_path):
    index = tmp_path / "RESULTS.md"
    _results.write_section("Env speed", "python x.py", "old figures", index, page="env_speed", summary="old")
    page = tmp_path / "results" / "env_speed.md"
    page.write_text(page.read_text() + "\nNote (by hand): kept.\n")
    index.write_text(
        "# Index\n\n## Env speed\n\nWhat it measures (by hand).\n\n" + index.read_text().split("\n\n", 2)[2]
    )
    _results.write_section("Env speed", "python x.py", "new figures", index, page="env_speed", summary="new")
    page_text, index_text = page.read_text(), index.read_text()
    assert "new figures" in page_text and "old figures" not in page_text and "Note (by hand): kept." in page_text
    assert "): new (commit" in index_text and "): old" not in index_text
    assert index_text.startswith("# Index\n\n## Env speed\n\nWhat it measures (by hand).")
    assert index_text.count("<!-- Env speed:start -->") == 1 and page_text.count("<!-- Env speed:start -->") == 1


def test_a_block_summary_is_shown_as_it_is_and_a_study_writes_its_readme(tmp_path):
    index = tmp_path / "RESULTS.md"
    table = "| task | success |\n|---|---|\n| PickCube | 94 [84, 100] |"
    _results.write_section("Simulated results (DP3)", "c", "whole", index, page="sim_table", summary=table)
    text = index.read_text()
    assert (
        table + "\n\nThe whole section: [Simulated results (DP3)](results/sim_table.md#simulated-results-dp3)" in text
    )
    readme = tmp_path / "study" / "README.md"
    readme.parent.mkdir()
    readme.write_text("# A study\n\nQuestion and answer, by hand.\n")
    _results.write_section("Where the policies fail", "c", "| cell |", readme)
    assert readme.read_text().startswith(
        "# A study\n\nQuestion and answer, by hand.\n\n<!-- Where the policies fail:start"
    )
    assert not (tmp_path / "study" / "results").exists()  # no page, no index entry


def test_the_anchor_is_the_headings_fragment_and_spread_a_range():
    assert (
        _results.anchor("Disturbance resistance (ADR): DP3 on PickCube") == "disturbance-resistance-adr-dp3-on-pickcube"
    )
    assert _results.anchor("Env speed (robosuite)") == "env-speed-robosuite"
    assert _results.spread([50, 50, 50]) == "50" and _results.spread([1.44, 20.2], "{:.1f}") == "1.4-20.2"
