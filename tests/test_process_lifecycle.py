"""fleet_bringup.run.process_lifecycle: domain reservation."""
import random

from fleet_bringup.run.process_lifecycle import reserve_domain


def test_domains_are_tried_from_a_random_one_and_a_held_one_is_passed_over(monkeypatch):
    monkeypatch.setattr(random, 'randrange', lambda n: 41)  # the coordinator's order would start at 1
    with reserve_domain() as first:
        assert 42 <= first <= 60  # 42, or the next free one if another process holds it
        with reserve_domain() as second:
            assert first < second <= 70  # the first is held: passed over
    monkeypatch.setattr(random, 'randrange', lambda n: 99)
    with reserve_domain() as wrapped:
        assert wrapped == 100 or 1 <= wrapped <= 20  # 100, then 1, 2, ...
