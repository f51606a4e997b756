"""The simulated Robotiq 3F measured against its datasheet (`dexdrake bench hand`'s experiments)."""

import json

import pytest

from dexdrake import hand
from dexdrake.benchmarks import hand as hand_calibration


@pytest.mark.parametrize("force_byte, datasheet", [(0, hand.DATASHEET_FINGERTIP_FORCE[0]),
                                                   (255, hand.DATASHEET_FINGERTIP_FORCE[1])])
def test_fingertip_force_matches_the_datasheet_within_25_percent(force_byte, datasheet):
    force = hand_calibration.fingertip_force(force_byte)
    assert force == pytest.approx(datasheet, rel=0.25)


@pytest.mark.parametrize("speed_byte, datasheet", [(0, hand.DATASHEET_CLOSING_SPEED[0]),
                                                   (255, hand.DATASHEET_CLOSING_SPEED[1])])
def test_free_closing_speed_matches_the_datasheet_within_25_percent(speed_byte, datasheet):
    speed = hand_calibration.closing_speed(speed_byte)
    assert speed == pytest.approx(datasheet, rel=0.25)


def test_pad_friction_is_about_one():
    assert hand_calibration.pad_friction() == pytest.approx(hand.DATASHEET_PAD_FRICTION, abs=0.15)


def test_the_hand_lifts_its_rated_payloads():
    assert hand_calibration.holds("fingertip", hand.DATASHEET_PAYLOAD["fingertip"])
    assert hand_calibration.holds("encompassing", hand.DATASHEET_PAYLOAD["encompassing"])


def test_a_fingertip_grip_cannot_hold_more_than_its_friction_allows():
    # Three pads at 60 N with friction about 1 carry at most ~18 kg; 25 kg must slip out.
    bound = 3 * hand.DATASHEET_FINGERTIP_FORCE[1] * 1.0 / 9.81
    assert not hand_calibration.holds("fingertip", 1.4 * bound)


def test_payload_scene_rejects_an_unknown_grip():
    from dexdrake.errors import DexdrakeError

    with pytest.raises(DexdrakeError, match="fingertip"):
        hand_calibration.holds("pinchy", 1.0)


@pytest.mark.slow
def test_bench_hand_prints_the_datasheet_figures_as_json(capsys):
    from dexdrake.cli.main import main

    assert main(["bench", "hand", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert set(figures) >= {"fingertip_force_n", "closing_speed_mm_s", "payload_kg", "pad_friction"}
    assert figures["fingertip_force_n"]["max"] == pytest.approx(60.0, rel=0.25)
    assert figures["payload_kg"]["fingertip"] >= hand.DATASHEET_PAYLOAD["fingertip"]
