"""apaa_jax.analysis.report and experiments/report.py: README's results table and docs/results.md's opening are
rendered from results/summary.json, which regenerates from the results folders it names; the comparison
and verdict rules on hand-made cells and rows; the command's writes, --check, --render and bad input."""

import dataclasses
from pathlib import Path

import pytest

from apaa_jax.analysis import report, results, stats

REPO = Path(__file__).resolve().parents[1]
SUMMARY = report.summary_file(REPO)


# --------------------------------------------------------------------------- the committed summary and documents


@pytest.mark.parametrize("name", list(report.DOCUMENTS))
def test_each_documents_generated_block_is_the_committed_summarys_own(name):
    start, end, render = report.DOCUMENTS[name]
    _, rows = report.read_summary(SUMMARY)
    # regenerate with: python experiments/report.py --render
    assert report.block((REPO / name).read_text(), start, end) == render(rows).strip()


def test_the_committed_summary_regenerates_from_the_results_it_names():
    sources, rows = report.read_summary(SUMMARY)
    assert sources and all((REPO / s.path).exists() for s in sources)
    # regenerate with: python experiments/report.py
    assert report.summary_text(sources, report.summary_rows(sources, REPO)) == SUMMARY.read_text()


# --------------------------------------------------------------------------- rows from cells


def close(x):
    """x as the rows keep it: to 6 significant digits."""
    return pytest.approx(x, rel=1e-5)


def _cells(evaluations, algos, *, warmup=0, seed=0):
    cells = results.synthetic_cells(envs=("hopper",), algos=algos, seeds=5, evaluations=evaluations, seed=seed)
    return [dataclasses.replace(c, config={**c.config, "warmup_steps": warmup}) for c in cells]


def test_each_baseline_is_compared_in_the_folder_where_it_ran_longest_beside_apaa_and_holm_spans_the_task():
    short = _cells(10, ("apaa", "sac", "td3"), warmup=600)  # evaluations every 500: the first is before any update
    long = _cells(20, ("apaa", "sac"), seed=1)
    rows = report.comparison_rows({"short": short, "long": long}, protocol="paper", n_boot=200)
    by = {(r.source, r.algo): r for r in rows}
    assert sorted(by) == [("long", "apaa"), ("long", "sac"), ("short", "apaa"), ("short", "td3")]
    ref, sac = (next(c for c in long if c.algo == a) for a in ("apaa", "sac"))
    final = {a: stats.final_return(c.eval_return) for a, c in (("apaa", ref), ("sac", sac))}  # the last 2 of 20
    assert by["long", "sac"].env_steps == 10_000 and by["short", "td3"].env_steps == 5_000
    assert by["long", "apaa"].iqm == close(stats.iqm(final["apaa"]))
    assert by["long", "sac"].diff == close(stats.iqm(final["apaa"]) - stats.iqm(final["sac"]))
    assert by["long", "sac"].p == close(stats.permutation_p_value(final["apaa"], final["sac"]))
    raw = [by["short", "td3"].p, by["long", "sac"].p]
    assert [by["short", "td3"].p_holm, by["long", "sac"].p_holm] == pytest.approx(list(stats.holm(raw)), rel=1e-5)
    # the untrained return: APAA's evaluation before its first update, pooled over the task's folders
    untrained = stats.iqm(next(c for c in short if c.algo == "apaa").eval_return[:, 0])
    assert all(r.untrained == close(untrained) for r in rows)
    assert by["long", "apaa"].diff is None and by["long", "apaa"].wall_s == close(ref.wall_s[-1])


def test_a_folder_without_the_reference_gives_no_rows_but_its_untrained_evaluations_count():
    lonely = _cells(4, ("apaa",), warmup=10_000)
    grid = _cells(10, ("apaa", "sac"), seed=2)
    rows = report.comparison_rows({"untrained": lonely, "grid": grid}, protocol="throughput", n_boot=200)
    assert {(r.source, r.algo) for r in rows} == {("grid", "apaa"), ("grid", "sac")}
    want = stats.iqm(lonely[0].eval_return.mean(axis=1))  # each seed's mean over its four evaluations
    assert all(r.untrained == close(want) for r in rows)


def test_an_answer_grids_recorded_untrained_return_is_its_tasks_untrained_in_the_summary(tmp_path):
    """An answer grid evaluates first after its warm-up, so its untrained return is the one ``--untrained`` records
    beside the cells (``layout.ANSWER_SPEC_NAME``): APAA's IQM over seeds of those figures, not a cell's evaluation."""
    import json

    from apaa_jax.analysis import layout

    folder = tmp_path / "results" / "answer" / "hopper"
    for cell in _cells(6, ("apaa", "sac"), seed=3):
        results.write_cell(cell, folder)
    figures = [5.0, 40.0, 12.0, 300.0, 22.0, 31.0]
    (folder / layout.ANSWER_SPEC_NAME).write_text(json.dumps(dict(task="hopper", untrained_return=dict(
        apaa=figures, sac=[1.0] * 6))))
    assert report.recorded_untrained(folder) == {"hopper": close(stats.iqm(figures))}
    assert report.recorded_untrained(tmp_path) == {}
    rows = report.summary_rows([report.Source("default", "results/answer/hopper")], tmp_path, n_boot=200)
    assert rows and all(r.untrained == close(stats.iqm(figures)) for r in rows)
    assert {r.protocol for r in rows} == {"default"} and "the task's default" in report.readme_table(rows)


# --------------------------------------------------------------------------- rendering hand-made rows


def _row(algo, iqm, low, high, *, task="hopper", protocol="paper", steps=30_000, untrained=20.0, **diff):
    return report.Row(task=task, protocol=protocol, algo=algo, iqm=iqm, low=low, high=high, seeds=10, env_steps=steps,
                      untrained=untrained, source=f"results/{protocol}-{steps}", **diff)


def _vs(algo, iqm, low, high, diff, p_holm, **kwargs):
    return _row(algo, iqm, low, high, diff=diff, diff_low=diff - 100, diff_high=diff + 100, p=p_holm / 2,
                p_holm=p_holm, **kwargs)


def test_verdicts_follow_the_holm_p_and_the_untrained_return():
    apaa = _row("apaa", 1_500.0, 1_000.0, 2_000.0)
    assert report.verdict(apaa, _vs("sac_t", 3_000.0, 2_900.0, 3_100.0, -1_500.0, 0.0003)) == "behind"
    assert report.verdict(apaa, _vs("ddpg", 300.0, 200.0, 400.0, 1_200.0, 0.049)) == "ahead"
    assert report.verdict(apaa, _vs("sac", 1_400.0, 900.0, 1_900.0, 100.0, 0.05)) == "not told apart"
    low = _row("apaa", 15.0, 5.0, 20.0)  # its interval's low end at or below the untrained 20
    assert report.verdict(low, _vs("td3", 10.0, 0.0, 19.0, 5.0, 0.001)) == "did not learn"
    assert report.verdict(low, _vs("sac", 300.0, 250.0, 350.0, -285.0, 0.001)) == "behind"  # one of the two learnt
    unmeasured = dataclasses.replace(low, untrained=None)
    assert report.verdict(unmeasured, dataclasses.replace(_vs("td3", 10.0, 0.0, 19.0, 5.0, 0.001), untrained=None)) == "ahead"


def test_the_readme_table_names_each_verdict_with_its_interval_and_says_not_measured():
    rows = [_row("apaa", 1_458.0, 963.0, 2_003.0, steps=262_144),
            _vs("sac_t", 3_073.0, 2_914.0, 3_181.0, -1_615.0, 0.00003, steps=262_144),
            _row("apaa", 300.0, 250.0, 350.0),
            _vs("td3", 280.0, 200.0, 340.0, 20.0, 1.0)]
    table = report.readme_table(rows, tasks=("hopper", "ant"), protocols=("paper", "throughput"))
    lines = table.splitlines()
    assert lines[0] == "| task | paper protocol | throughput regime |"
    assert lines[2] == ("| hopper | APAA behind SAC-t −1,615 [−1,715, −1,515] (at 262,144); not told apart from TD3 +20 "
                        "[−80, 120] (at 30,000) (10 seeds each, 30,000–262,144 env steps per seed, untrained 20) "
                        "| not measured |")
    assert lines[3] == "| ant | not measured | not measured |"


def test_the_results_opening_tables_every_cut_and_gives_each_task_a_sentence():
    rows = [_row("apaa", 426.0, 339.0, 605.0, protocol="throughput", steps=2_097_152, untrained=None),
            _vs("sac_t", 378.0, 294.0, 460.0, 48.0, 1.0, protocol="throughput", steps=2_097_152, untrained=None),
            _row("apaa", -10.0, -17.0, 3.0, task="ant", untrained=90.0),
            _vs("ddpg", -30.0, -42.0, -17.0, 19.0, 0.0044, task="ant", untrained=90.0)]
    text = report.results_opening(rows, tasks=("hopper", "ant"), protocols=("paper", "throughput"))
    table = [line for line in text.splitlines() if line.startswith("|")]
    assert table[0] == "| task | protocol | env steps per seed | seeds | APAA | DDPG | SAC-t | untrained | results |"
    assert table[2] == ("| hopper | throughput regime | 2,097,152 | 10 | 426 [339, 605] |  | 378 [294, 460] | – | "
                        "[throughput-2097152](../results/throughput-2097152/) |")
    assert table[3].startswith("| ant | paper protocol | 30,000 | 10 | −10 [−17, 3] | −30 [−42, −17] |  | 90 |")
    assert ("- **hopper.** Paper protocol: not measured. Throughput regime (10 seeds each, 2,097,152 env steps per "
            "seed, untrained not measured): APAA not told apart from SAC-t +48 [−52, 148] (Holm p = 1).") in text
    assert ("- **ant.** Paper protocol (10 seeds each, 30,000 env steps per seed, untrained 90): APAA did not learn, "
            "nor did DDPG +19 [−81, 119] (Holm p = 0.0044). Throughput regime: not measured.") in text


def test_a_baseline_row_without_the_references_row_at_its_cut_is_refused():
    with pytest.raises(ValueError, match="hopper paper td3 at 30,000 env steps has no apaa row at that cut"):
        report.readme_table([_vs("td3", 280.0, 200.0, 340.0, 20.0, 1.0)])


def test_figures_print_with_the_minus_sign_and_small_p_as_a_bound():
    assert report._ci(-1615.4, -2116.0, -1061.0, signed=True) == "−1,615 [−2,116, −1,061]"
    assert report._n(-0.3, signed=True) == "+0" and report._n(-0.3) == "0" and report._n(48.0, signed=True) == "+48"
    assert report._p(6.5e-5) == "Holm p < 0.0001" and report._p(0.41) == "Holm p = 0.41"


# --------------------------------------------------------------------------- the files


def test_the_summary_round_trips_and_refuses_what_it_is_not(tmp_path):
    rows = [_row("apaa", 1_458.123456789, 963.0, 2_003.0), _vs("sac_t", 3_073.0, 2_914.0, 3_181.0, -1_615.0, 0.00003)]
    sources = [report.Source("paper", "results/paper-30000")]
    path = tmp_path / "summary.json"
    assert report.write_files({path: report.summary_text(sources, rows)}) == [path]
    assert report.write_files({path: report.summary_text(sources, rows)}) == []  # nothing differs, nothing written
    back_sources, back = report.read_summary(path)
    assert back_sources == sources and back[1] == rows[1] and back[0].iqm == 1_458.12
    (tmp_path / "other.json").write_text('{"kind": "apaa_jax.cell"}')
    with pytest.raises(ValueError, match="is not a results summary"):
        report.read_summary(tmp_path / "other.json")
    with pytest.raises(ValueError, match="unknown field.s. colour"):
        report.Row.from_dict({**dataclasses.asdict(rows[0]), "colour": "red"})


def test_replace_block_rewrites_between_the_markers_and_refuses_a_missing_one():
    text = "intro\n<!-- a -->\nold\n<!-- b -->\noutro\n"
    assert report.replace_block(text, "<!-- a -->", "<!-- b -->", "new\n") == "intro\n<!-- a -->\nnew\n<!-- b -->\noutro\n"
    with pytest.raises(ValueError, match="must each appear once"):
        report.replace_block("intro\n<!-- b -->\n<!-- a -->\n", "<!-- a -->", "<!-- b -->", "new")


# --------------------------------------------------------------------------- experiments/report.py


@pytest.fixture
def checkout(tmp_path):
    """A repository root with the two documents' markers and one grid of synthetic results."""
    for name, (start, end, _) in report.DOCUMENTS.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(f"# {name}\n\n{start}\nstale\n{end}\n\nmore\n")
    for cell in _cells(10, ("apaa", "sac")):
        results.write_cell(cell, tmp_path / "results" / "grid")
    return tmp_path


def _cli(*args):
    from experiments import report as cli

    try:
        return cli.main([str(a) for a in args])
    except SystemExit as exit_:
        return exit_.code


def test_the_command_writes_the_summary_and_blocks_then_checks_and_renders(checkout, capsys, monkeypatch):
    assert _cli("--root", checkout, "--source", "paper=results/grid") == 0
    sources, rows = report.read_summary(report.summary_file(checkout))
    assert sources == [report.Source("paper", "results/grid")] and {r.algo for r in rows} == {"apaa", "sac"}
    readme = (checkout / "README.md").read_text()
    assert "stale" not in readme and report.readme_table(rows) in readme and readme.endswith("\n\nmore\n")
    assert _cli("--root", checkout, "--check") == 0
    monkeypatch.chdir(checkout)
    assert _cli("--check") == 0  # the repository root defaults to the current directory
    (checkout / "README.md").write_text(readme.replace("| hopper |", "| hopper (edited) |"))
    capsys.readouterr()
    assert _cli("--root", checkout, "--check") == 1
    assert capsys.readouterr().out.strip() == f"would change {checkout / 'README.md'}"
    assert "(edited)" in (checkout / "README.md").read_text()  # --check writes nothing
    assert _cli("--root", checkout, "--render") == 0
    assert (checkout / "README.md").read_text() == readme


@pytest.mark.parametrize("args, message", [
    (("--source", "paper"), "expected PROTOCOL=PATH; got 'paper'"),
    (("--source", "paper=results/missing"), "results/missing is not a directory"),
    (("--render", "--source", "paper=results/grid"), "--render: renders the summary as it is"),
])
def test_the_command_refuses_bad_input_with_one_line_writing_nothing(checkout, capsys, args, message):
    before = {p: p.read_text() for p in checkout.rglob("*.md")}
    assert _cli("--root", checkout, *args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert {p: p.read_text() for p in checkout.rglob("*.md")} == before
    assert not report.summary_file(checkout).exists()


def test_the_answers_report_brings_the_summary_to_its_grids_and_prints_one_sentence_per_task(checkout):
    """``experiments/answer.py --report``'s verdict: in a repository the summary's answer sources become the
    done tasks' grids (its other sources kept), the documents are rendered from it, and the sentence printed is
    the opening's own; elsewhere nothing is written and the sentences come from the grids alone."""
    from apaa_jax.analysis import layout
    from apaa_jax.studies.answer import verdict

    root = checkout / "results"
    for cell in _cells(8, ("apaa", "sac_t"), seed=4):
        results.write_cell(cell, layout.answer_folder(root, "hopper"))
    grid = report.Source("paper", "results/grid")
    (root / "summary.json").write_text(report.summary_text([grid], report.summary_rows([grid], checkout, n_boot=200)))
    lines = verdict(root, ["hopper"])
    sources, rows = report.read_summary(root / "summary.json")
    assert sources == [report.Source("default", "results/answer/hopper"), grid]
    assert len(lines) == 1 and lines[0].startswith("- **hopper.** The task's default (5 seeds each, 4,000 env steps")
    assert lines[0] in (checkout / "docs" / "results.md").read_text()
    assert "the task's default" in (checkout / "README.md").read_text()
    before = {p: p.read_text() for p in (root / "summary.json", checkout / "README.md")}
    assert verdict(root, ["hopper"]) == lines and all(p.read_text() == text for p, text in before.items())
    elsewhere = checkout / "copy"
    for cell in _cells(8, ("apaa", "sac_t"), seed=4):
        results.write_cell(cell, layout.answer_folder(elsewhere, "hopper"))
    assert verdict(elsewhere, ["hopper"]) == lines and not (elsewhere / "summary.json").exists()
    assert verdict(root, []) == []
