"""fleet_common.graph_watch: what a node says of the strangers it finds, and when."""
from fleet_common import graph_watch


def test_a_finding_is_reported_when_it_changes_and_again_each_repeat_period():
    report = graph_watch._RepeatedReport()
    repeat = graph_watch.FOREIGN_REPEAT
    assert not report.changed([]) and not report.due([], 0.0)  # nothing found: nothing said
    assert report.changed(['a']) and report.due(['a'], 0.0)
    assert not report.changed(['a']) and not report.due(['a'], 0.5 * repeat)
    assert report.due(['a'], 1.01 * repeat)  # still there: said again, not logged again
    assert report.changed(['a', 'b']) and report.due(['a', 'b'], 1.02 * repeat)  # changed: at once
    assert not report.due([], 5 * repeat)
    assert not report.changed(['a', 'b']) and not report.due(['a', 'b'], 2.0 * repeat)
    assert report.due(['a', 'b'], 2.03 * repeat)
