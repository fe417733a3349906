"""The weights' validation-record schema that scripts/ship_weights.py writes and `auto` reads."""

from __future__ import annotations

import json

import pytest

from stereopipe.matchers.select import beats_sgm, fusion_helps
from stereopipe.matchers.validation_record import ValidationRecord, ValidationRecordError


def _record(**over) -> ValidationRecord:
    return ValidationRecord.from_scores(
        "bad-2_all", {"f/a": 0.2, "f/b": 0.4}, {"f/a": 0.3, "f/b": 0.3}, fusion={"f/a": 0.1, "f/b": 0.3},
        command="stereopipe eval ...", tables={"SGM": {"epe_all": {"f/a": 1.0, "f/b": 2.0}}}, **over)


def test_round_trip_through_json() -> None:
    record = _record()
    assert record.scenes == ("f/a", "f/b")
    assert record.cfpnet_mean == pytest.approx(0.3) and record.sgm_mean == pytest.approx(0.3)
    assert record.fusion_mean == pytest.approx(0.2)
    data = json.loads(json.dumps(record.to_dict()))  # what the checkpoint's metadata stores
    assert set(data) == {"scenes", "metric", "lower_is_better", "cfpnet", "sgm", "cfpnet_mean", "sgm_mean",
                         "fusion_mean", "command", "tables"}
    again = ValidationRecord.from_dict(data)
    assert again == record
    assert ValidationRecord.from_metadata({"validation": data}) == record
    assert ValidationRecord.from_metadata({}) is None
    no_fusion = ValidationRecord.from_dict({k: v for k, v in data.items() if k != "fusion_mean"})
    assert no_fusion.fusion_mean is None and "fusion_mean" not in no_fusion.to_dict()


def test_verdicts_follow_the_direction_of_the_metric() -> None:
    better = ValidationRecord.from_scores("bad-2_all", {"a": 0.1}, {"a": 0.2}, fusion={"a": 0.05})
    assert better.beats_sgm and better.fusion_helps
    assert beats_sgm({"validation": better.to_dict()})[0] is True
    assert fusion_helps({"validation": better.to_dict()})[0] is True
    higher = ValidationRecord.from_scores("density", {"a": 0.1}, {"a": 0.2}, lower_is_better=False)
    assert not higher.beats_sgm and not higher.fusion_helps  # no fusion measured: off
    verdict, text = beats_sgm({"validation": higher.to_dict()})
    assert verdict is False and "higher is better" in text and "1 scenes" in text


def test_invalid_records_are_refused_with_the_field_named() -> None:
    with pytest.raises(ValidationRecordError, match="cover different scenes"):
        ValidationRecord.from_scores("m", {"a": 0.1}, {"b": 0.2})
    with pytest.raises(ValidationRecordError, match="no sgm_mean"):
        ValidationRecord.from_dict({"cfpnet_mean": 0.1})
    with pytest.raises(ValidationRecordError, match="cfpnet_mean must be a number"):
        ValidationRecord.from_dict({"cfpnet_mean": "x", "sgm_mean": 0.1})
    with pytest.raises(ValidationRecordError, match="sgm_mean must be finite"):
        ValidationRecord.from_dict({"cfpnet_mean": 0.1, "sgm_mean": float("nan")})
    with pytest.raises(ValidationRecordError, match=r"no sgm value for scenes \['b'\]"):
        ValidationRecord(("a", "b"), "m", 0.1, 0.2, cfpnet={"a": 0.1, "b": 0.1}, sgm={"a": 0.2})
    # the readers turn an unusable record into "no verdict", with the reason
    verdict, text = beats_sgm({"validation": {"cfpnet_mean": "x", "sgm_mean": 0.1}})
    assert verdict is None and "unusable" in text
    assert fusion_helps({"validation": {"cfpnet_mean": 0.1}})[0] is False
