"""Large moves on the nonlinear plant (tlw.design.large_moves): steps of 0.3 and 0.55 m and
moves to 20 mm from a stroke end, far outside the 10 mm step the designs are sized for.

The MPC must keep off the penalty end stops at 1.4 and 2.6 m, reach the target within
0.1 mm and settle (the verdict of tlw.design.verdict); the table must say what each run did,
including an end-stop contact where there is one (the LQR design, which has no stroke
limits, runs into the stop on the 0.55 m step). Every run is seeded (noise seed 0).
"""

import pytest

from tlw.design.base import DesignError
from tlw.design.catalogue import build_controller
from tlw.design.large_moves import COLUMNS, LARGE_MOVES, POSITION_BAND_M, run_large_moves
from tlw.design.mpc import MPC
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.sweeps import load_mass_variants
from tlw.plant import load_params

PARAMS = load_params()
S_MIN, S_MAX = PARAMS.geometry.stroke_min_m, PARAMS.geometry.stroke_max_m


@pytest.fixture(scope="module")
def mpc_table():
    return run_large_moves(("mpc",), PARAMS)


def test_mpc_keeps_off_the_end_stops_and_settles_on_every_large_move(mpc_table):
    """Every move, including the 0.55 m step and the moves to 20 mm from either end: the true
    stroke stays inside the range with room to spare, reaches the target within 0.1 mm and
    the verdict is "settled"."""
    assert list(mpc_table["move"]) == list(LARGE_MOVES)
    for row in mpc_table.itertuples():
        assert not row.end_stop_contact, row.move
        assert S_MIN < row.stroke_min_m and row.stroke_max_m < S_MAX, row.move
        # 15 mm: a move that ends 20 mm from the end keeps at least 3/4 of that room
        # (measured: the full 20 mm, the overshoot is below 2 um)
        assert row.end_clearance_m > 0.015, row.move
        assert row.reached and row.time_to_position_s is not None, row.move
        # 2.5 s: the profile's 1.2 s for 0.55 m plus the damped approach (measured 1.5-2.0 s)
        assert row.time_to_position_s < 2.5, row.move
        # 1 %: no overshoot to speak of (measured below 0.001 %)
        assert row.overshoot_percent < 1.0, row.move
        assert row.status == "settled", row.move


def test_mpc_ends_within_the_position_band(mpc_table):
    """The figures are the run's: rerun the move to 20 mm from the top end and check the last
    stroke against the target and the reported extremes."""
    dm = design_model_from_plant(PARAMS)
    start, target = LARGE_MOVES["to 20 mm from the top end"]
    res = run_closed_loop(build_controller("mpc", dm), PARAMS,
                          Scenario(duration_s=3.0, step_m=target - start, initial_stroke_m=start,
                                   step_time_s=0.2, noise=True, seed=0))
    assert abs(res.stroke_m[-1] - target) <= POSITION_BAND_M
    row = mpc_table.set_index("move").loc["to 20 mm from the top end"]
    assert row.stroke_max_m == pytest.approx(res.stroke_m.max(), abs=1e-12)   # same seeded run


def test_without_the_move_profile_the_mpc_hits_the_end_stop():
    """The reason for the profile. Unshaped, the lightly damped tuning (Q_velocity = 10)
    overshoots into the stop at 2.6 m on the 0.55 m step (measured 2.6011 m), its soft stroke
    rows notwithstanding; the damped default tuning does so on the plant with twice the load
    mass moving over the whole stroke, 1.42 -> 2.58 m (measured 2.6010 m). With the profile
    the same heavy move keeps its 20 mm (measured 19.97 mm)."""
    dm = design_model_from_plant(PARAMS)
    start, target = LARGE_MOVES["step 0.55 m"]
    res = run_closed_loop(MPC(dm, Q_velocity=10.0, move_limits=None), PARAMS,
                          Scenario(duration_s=1.0, step_m=target - start, initial_stroke_m=start,
                                   step_time_s=0.2, noise=True, seed=0))
    assert res.stroke_m.max() >= S_MAX
    (_, heavy), = load_mass_variants(PARAMS, [2.0])
    move = Scenario(duration_s=2.5, step_m=2.58 - 1.42, initial_stroke_m=1.42, step_time_s=0.2,
                    noise=True, seed=0)
    unshaped = run_closed_loop(MPC(dm, move_limits=None), heavy, move)
    assert unshaped.stroke_m.max() >= S_MAX
    shaped = run_closed_loop(MPC(dm), heavy, move)
    # 15 mm: as in the test above
    assert S_MAX - shaped.stroke_m.max() > 0.015


def test_the_table_has_its_columns_and_reports_an_end_stop_contact():
    """LQR and PI on the 0.55 m step: one row each, the documented columns and types; the LQR
    design (no stroke limits) touches the stop (measured 2.6017 m) and the table says so."""
    table = run_large_moves(("lqr", "pi"), PARAMS, moves=("step 0.55 m",))
    assert tuple(table.columns) == COLUMNS
    assert list(table["controller"]) == ["lqr", "pi"]
    assert table["reached"].dtype == bool and table["end_stop_contact"].dtype == bool
    lqr = table.iloc[0]
    assert lqr.end_stop_contact and lqr.status == "end_stop" and lqr.stroke_max_m >= S_MAX
    assert lqr.end_clearance_m < 0                       # inside the stop
    for row in table.itertuples():
        assert (row.time_to_position_s is None) == (not row.reached)
        assert 0.0 <= row.saturated_fraction <= 1.0
        assert isinstance(row.overshoot_percent, float)


@pytest.mark.parametrize("kwargs, message", [
    ({"names": ("mpc", "nope")}, "names: expected controllers from"),
    ({"names": ()}, "names: expected controllers from"),
    ({"moves": ("to the moon",)}, "moves: expected names from"),
    ({"duration_s": 0.1}, "duration_s: expected a run longer than the step time"),
])
def test_bad_arguments_say_what_was_expected(kwargs, message):
    with pytest.raises(DesignError, match=message):
        run_large_moves(**kwargs)
