"""``api.answers``: the key is equal exactly for equal requests, the store keeps the most recently
used results within its JSON budget."""

from __future__ import annotations

import asyncio
import json

import pytest

from api.answers import FairGate, StoredAnswers, answer_key
from api.pool import BusyError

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
    size = len(json.dumps(result, separators=(",", ":")))  # kept as compact JSON
    answers = StoredAnswers(max_bytes=2 * size)
    answers.put("a", result)
    answers.put("b", result)
    assert answers.get("a").result is result  # now the most recently used
    answers.put("c", result)
    assert answers.get("b") is None
    assert answers.get("a").result is result and answers.get("c").result is result
    assert len(answers) == 2 and answers.bytes == 2 * size
    assert (answers.hits, answers.misses) == (3, 1)
    answers.put("big", {"samples": list(range(1000))})  # larger than the whole budget
    assert answers.get("big") is None and len(answers) == 2
    answers.put("a", result)  # again under the same key: counted once
    assert answers.bytes == 2 * size
    assert len(StoredAnswers(0)) == 0
    with pytest.raises(ValueError):
        StoredAnswers(-1)


def test_an_answer_is_its_result_with_its_own_compute_time_and_the_matching_json() -> None:
    answers = StoredAnswers(max_bytes=10_000)
    result = {"status": "ok", "compute_time_s": 1.5, "path": [{"x": 1.0, "y": 2.0}], "k": "é"}
    answers.put("a", result)
    answered = answers.get("a").answered_in(0.25)
    assert answered == {**result, "compute_time_s": 0.25}
    assert json.loads(answered.text) == answered  # the text the store writes and the reply sends
    assert result["compute_time_s"] == 1.5  # the kept result is not changed
    answers.put("empty", {})
    only_time = answers.get("empty").answered_in(0.5)
    assert json.loads(only_time.text) == only_time == {"compute_time_s": 0.5}


async def _enter(gate: FairGate, client: str, log: list, hold: asyncio.Event) -> None:
    async with gate.place(client):
        log.append(client)
        await hold.wait()


async def _settle() -> None:
    for _ in range(5):
        await asyncio.sleep(0)


def test_the_gate_lets_another_client_in_past_a_flooding_one_and_refuses_the_flood() -> None:
    async def scenario() -> None:
        gate = FairGate(slots=2, client_share=0.5, client_places=3, max_waiting=10)
        log: list[str] = []
        hold = {name: asyncio.Event() for name in ("hammer", "victim")}
        flood = [asyncio.create_task(_enter(gate, "hammer", log, hold["hammer"])) for _ in range(3)]
        await _settle()
        assert log == ["hammer"] and gate.in_gate("hammer") == 3  # one made, two waiting
        with pytest.raises(BusyError) as refused:
            async with gate.place("hammer"):
                raise AssertionError("a fourth answer of the hammer got in")
        assert refused.value.reason == "client" and gate.refused == 1
        assert "OMNIPLAN_CLIENT_MAX_SHARE" in refused.value.detail
        victim = asyncio.create_task(_enter(gate, "victim", log, hold["victim"]))
        await _settle()
        assert log == ["hammer", "victim"]  # in at once, ahead of the hammer's waiting two
        hold["victim"].set()
        await victim
        assert log == ["hammer", "victim"]  # the hammer's share is one at a time
        hold["hammer"].set()
        await asyncio.gather(*flood)
        assert log == ["hammer", "victim", "hammer", "hammer"] and gate.in_gate("hammer") == 0

    asyncio.run(scenario())


def test_waiting_answers_are_let_in_round_robin_and_a_caller_that_leaves_frees_its_place() -> None:
    async def scenario() -> None:
        gate = FairGate(slots=1, client_share=1.0, client_places=4, max_waiting=5)
        log: list[str] = []
        go = asyncio.Event()
        first = asyncio.create_task(_enter(gate, "a", log, go))
        await _settle()
        tasks = [asyncio.create_task(_enter(gate, c, log, go)) for c in "aaabb"]
        await _settle()
        assert log == ["a"] and gate.in_gate("a") == 4 and gate.in_gate("b") == 2
        with pytest.raises(BusyError) as full:  # 5 waiting, the limit: not c's fault, a 503
            async with gate.place("c"):
                raise AssertionError("c got in past the waiting limit")
        assert full.value.reason == "service" and "OMNIPLAN_MAX_QUEUED_PLANS" in full.value.detail
        tasks[1].cancel()  # one of a's waiting answers: its client went away
        await _settle()
        assert gate.in_gate("a") == 3
        go.set()
        await first
        await asyncio.gather(*tasks, return_exceptions=True)
        assert log == ["a", "a", "b", "a", "b"]  # a's, b's, a's, b's: round-robin
        assert gate.in_gate("a") == gate.in_gate("b") == 0

    asyncio.run(scenario())
