"""``api.answers``: the key is equal exactly for equal requests, the store keeps the most recently
used results within its JSON budget."""

from __future__ import annotations

import json

import pytest

from api.answers import StoredAnswers, answer_key

START, GOAL = {"x": 1.0, "y": 2.0, "yaw": 0.0}, {"x": 5.0, "y": 2.0, "yaw": 1.5}


def test_the_key_is_equal_for_equal_requests_only() -> None:
    key = answer_key("t", START, GOAL, {"k": 2, "f_safe": 30.0}, None)
    # Mapping order does not matter; every value does.
    assert key == answer_key(
        "t", dict(reversed(START.items())), GOAL, {"f_safe": 30.0, "k": 2}, None
    )
    for other in (
        answer_key("u", START, GOAL, {"k": 2, "f_safe": 30.0}, None),
        answer_key("t", GOAL, START, {"k": 2, "f_safe": 30.0}, None),
        answer_key("t", START, GOAL, {"k": 3, "f_safe": 30.0}, None),
        answer_key("t", START, GOAL, {"k": 2}, None),
        answer_key("t", START, GOAL, {"k": 2, "f_safe": 30.0}, {"name": "heavy"}),
        answer_key("t", {**START, "x": 1.0 + 1e-12}, GOAL, {"k": 2, "f_safe": 30.0}, None),
    ):
        assert other != key


def test_least_recently_used_results_leave_past_the_budget() -> None:
    result = {"status": "ok", "samples": list(range(100))}
    size = len(json.dumps(result))
    answers = StoredAnswers(max_bytes=2 * size)
    answers.put("a", result)
    answers.put("b", result)
    assert answers.get("a") is result  # now the most recently used
    answers.put("c", result)
    assert answers.get("b") is None and answers.get("a") is result and answers.get("c") is result
    assert len(answers) == 2 and answers.bytes == 2 * size
    assert (answers.hits, answers.misses) == (3, 1)
    answers.put("big", {"samples": list(range(1000))})  # larger than the whole budget
    assert answers.get("big") is None and len(answers) == 2
    answers.put("a", result)  # again under the same key: counted once
    assert answers.bytes == 2 * size
    assert len(StoredAnswers(0)) == 0
    with pytest.raises(ValueError):
        StoredAnswers(-1)
