"""Table I's paper columns: each of our rows beside the paper's row of the same setting."""

from drake_jointest.experiments.report import PAPER_TABLE_I, table_markdown


def row_cells(table: str, name: str) -> list[str]:
    (line,) = [x for x in table.splitlines() if x.startswith(f"| *{name}* |")]
    return [c.strip() for c in line.strip("|").split("|")]


def test_the_paper_prefilter_row_shows_the_papers_kkf_online_numbers():
    ours = {"pos_mm": 1.0, "vel_mm_s": 2.0, "acc_mm_s2": 3.0}
    names = ("Motor", "KKF-Online", "KKF-Online-Paper", "InvKine")
    report = {"tcp_rms": {name: ours for name in names}, "paper_scenario": True}
    table = table_markdown(report)
    paper = lambda name: [f"{x:.3f}" for x in PAPER_TABLE_I[name]]
    # The last three cells are the paper's pos / vel / acc.
    assert row_cells(table, "KKF-Online-Paper")[-3:] == paper("KKF-Online")
    assert row_cells(table, "KKF-Online")[-3:] == ["—"] * 3       # not the paper's setting
    assert row_cells(table, "Motor")[-3:] == paper("Motor")
    # InvKine now runs the deflection routing too: not the paper's setting either.
    assert row_cells(table, "InvKine")[-3:] == ["—"] * 3
    # A method outside Table I (a -Cal one) gets its row, without paper numbers.
    cal = table_markdown({**report, "tcp_rms": {**report["tcp_rms"], "KKF-Offline-Cal": ours}})
    assert row_cells(cal, "KKF-Offline-Cal")[-3:] == ["—"] * 3
    # Without the paper's scenario there are no paper columns at all.
    plain = table_markdown({**report, "paper_scenario": False})
    assert len(row_cells(plain, "KKF-Online-Paper")) == 5
