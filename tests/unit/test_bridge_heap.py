"""The flight's heap handling: frozen while flights run; in virtual time raised gen-0 and gen-1 thresholds, put back after."""

import gc

import pytest

from mecflight.bridge import flight


@pytest.fixture(autouse=True)
def _restore_gc():
    before, host_froze = gc.get_threshold(), gc.get_freeze_count() > 0  # tests/conftest.py freezes the session's heap
    gc.unfreeze()
    yield
    gc.set_threshold(*before)
    gc.unfreeze()
    if host_froze:
        gc.collect()
        gc.freeze()


def test_virtual_flight_raises_young_thresholds_and_restores_them():
    gc.set_threshold(700, 10, 10)
    flight._freeze_heap(virtual=True)
    try:
        assert gc.get_threshold() == (*flight.VIRTUAL_GC_THRESHOLDS, 10)
        assert gc.get_freeze_count() > 0
    finally:
        flight._thaw_heap()
    assert gc.get_threshold() == (700, 10, 10)
    assert gc.get_freeze_count() == 0


def test_wall_clock_flight_keeps_thresholds():
    gc.set_threshold(700, 10, 10)
    flight._freeze_heap(virtual=False)
    try:
        assert gc.get_threshold() == (700, 10, 10)
    finally:
        flight._thaw_heap()
    assert gc.get_threshold() == (700, 10, 10)


def test_nested_flights_restore_when_the_last_ends():
    gc.set_threshold(500, 7, 9)
    flight._freeze_heap(virtual=True)
    flight._freeze_heap(virtual=True)
    flight._thaw_heap()
    assert gc.get_threshold() == (*flight.VIRTUAL_GC_THRESHOLDS, 9)  # one flight still runs
    flight._thaw_heap()
    assert gc.get_threshold() == (500, 7, 9)


def test_a_higher_threshold_is_kept():
    gc.set_threshold(50_000, 100, 10)
    flight._freeze_heap(virtual=True)
    try:
        assert gc.get_threshold() == (50_000, 100, 10)
    finally:
        flight._thaw_heap()
    assert gc.get_threshold() == (50_000, 100, 10)


def test_a_heap_its_host_froze_stays_frozen():
    gc.freeze()
    frozen = gc.get_freeze_count()
    flight._freeze_heap(virtual=True)
    try:
        assert gc.get_freeze_count() == frozen
    finally:
        flight._thaw_heap()
    assert gc.get_freeze_count() == frozen > 0
