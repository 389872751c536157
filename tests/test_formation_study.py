"""fleet_bringup.analysis.formation_study: every reference method flown and judged by the same rows."""
from fleet_bringup.analysis import formation_study


def test_the_study_tells_the_methods_apart():
    rows = formation_study.run_study(scenarios=('paper_formation',), planes=('3d',), duration=45.0, workers=1)
    assert [row['variant'] for row in rows] == list(formation_study.VARIANTS)
    by_name = {row['variant']: row for row in rows}
    default = next(row for name, row in by_name.items() if name.endswith('(default)'))
    assert default['meets_targets']
    assert default['worst_relocation_settle_s'] < 10.0
    # the second-order field on measured poses rings: more than 2 crossings per hold
    old = by_name['second order on measured poses (k_a 2, k_r 4, c 2.8)']
    assert old['max_crossings'] > 2 and not old['meets_targets']
    table = formation_study.markdown_table(rows)
    assert table.count('\n') == len(rows) + 1 and '| met |' in table and '| missed |' in table


def test_summary_of_a_hold_that_never_settles_misses_the_targets():
    hold = {'settle_time': None, 'crossings': {'uav1': 0}, 'peak_excursion': {'uav1': 0.3},
            'end_leader_distance_error': 0.3, 'end_pair_distance_error': 0.0}
    metrics = {'holds': [dict(hold, settle_time=4.0), hold], 'min_pair_distance': 2.0}
    row = formation_study.summarise(metrics)
    assert row['worst_relocation_settle_s'] is None and not row['meets_targets']
