"""``api.answers``: the key is equal exactly for equal requests, the store keeps the most recently
used results within its JSON budget."""

from __future__ import annotations

import asyncio
import json
import threading
import time

import pytest

from api.answers import FairGate, KeptText, StoredAnswers, answer_key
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


def test_asking_whether_a_result_is_kept_neither_uses_nor_counts_it() -> None:
    result = {"status": "ok", "samples": list(range(100))}
    size = len(json.dumps(result, separators=(",", ":")))
    answers = StoredAnswers(max_bytes=2 * size)
    kept = answers.put("a", result)
    assert kept is not None and kept.result is result  # put returns what it kept
    answers.put("b", result)
    assert "a" in answers and "z" not in answers
    assert (answers.hits, answers.misses) == (0, 0)
    answers.put("c", result)  # "a" is still the least recently used: asking did not use it
    assert "a" not in answers and "b" in answers and "c" in answers
    assert answers.put("big", {"samples": list(range(1000))}) is None  # not kept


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


def test_a_kept_text_is_kept_whole_in_the_same_budget() -> None:
    """``put_text`` keeps a document's JSON text as it is (no field taken out) and nothing
    parsed beside it, in the same least-recently-used budget as plan results."""
    result = {"status": "ok", "samples": list(range(100))}
    size = len(json.dumps(result, separators=(",", ":")))
    text = json.dumps({"type": "FeatureCollection", "compute_time_s": 2.0, "pad": "x" * size})
    answers = StoredAnswers(max_bytes=size + len(text))
    answers.put("plan", result)
    kept = answers.put_text("doc", text)
    # The text alone: no parsed document beside it, and no plan result to answer with.
    assert type(kept) is KeptText and kept == KeptText(text)
    assert answers.get("doc").text == text and answers.bytes == size + len(text)
    assert not hasattr(kept, "answered_in")
    answers.put_text("doc2", "{}")  # past the budget: the least recently used (the plan) goes
    assert answers.get("plan") is None and answers.get("doc") is not None
    assert answers.put_text("huge", " " * (size + len(text) + 1)) is None


class _Work:
    """Blocking work for the gate's threads: each call logs its client, then waits for its
    client's event (set from the test's event loop)."""

    def __init__(self, *clients: str) -> None:
        self.log: list[str] = []
        self.go = {c: threading.Event() for c in clients}

    def __call__(self, client: str) -> str:
        self.log.append(client)
        assert self.go[client].wait(30)
        return client

    async def enter(self, gate: FairGate, client: str, until: float | None = None) -> str:
        return await gate.run(client, self, client, until=until)


async def _until(predicate, timeout_s: float = 30.0) -> None:
    ends = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < ends, "timed out"
        await asyncio.sleep(0.005)


async def _settle() -> None:
    await asyncio.sleep(0.05)  # nothing else would happen: a gate's waiting calls stay waiting


def test_the_gate_lets_another_client_in_past_a_flooding_one_and_refuses_the_flood() -> None:
    async def scenario() -> None:
        gate = FairGate(slots=2, client_share=0.5, client_places=3, max_waiting=10)
        work = _Work("hammer", "victim")
        flood = [asyncio.create_task(work.enter(gate, "hammer")) for _ in range(3)]
        await _until(lambda: work.log == ["hammer"])
        await _settle()
        assert work.log == ["hammer"] and gate.in_gate("hammer") == 3  # one in, two waiting
        with pytest.raises(BusyError) as refused:
            await gate.run("hammer", work, "hammer")
        assert refused.value.reason == "client" and gate.refused == 1
        assert "OMNIPLAN_CLIENT_MAX_SHARE" in refused.value.detail
        victim = asyncio.create_task(work.enter(gate, "victim"))
        await _until(lambda: work.log == ["hammer", "victim"])  # at once, ahead of the two
        work.go["victim"].set()
        assert await victim == "victim"
        await _settle()
        assert work.log == ["hammer", "victim"]  # the hammer's share is one at a time
        work.go["hammer"].set()
        assert await asyncio.gather(*flood) == ["hammer"] * 3
        assert work.log == ["hammer", "victim", "hammer", "hammer"]
        assert gate.in_gate("hammer") == 0

    asyncio.run(scenario())


def test_waiting_calls_are_let_in_round_robin_and_a_caller_that_leaves_frees_its_place() -> None:
    async def scenario() -> None:
        gate = FairGate(slots=1, client_share=1.0, client_places=4, max_waiting=5)
        work = _Work("a", "b")
        first = asyncio.create_task(work.enter(gate, "a"))
        await _until(lambda: work.log == ["a"])
        tasks = [asyncio.create_task(work.enter(gate, c)) for c in "aaabb"]
        await _settle()
        assert work.log == ["a"] and gate.in_gate("a") == 4 and gate.in_gate("b") == 2
        with pytest.raises(BusyError) as full:  # 5 waiting, the limit: not c's fault, a 503
            await gate.run("c", work, "c")
        assert full.value.reason == "service" and "OMNIPLAN_MAX_QUEUED_PLANS" in full.value.detail
        tasks[1].cancel()  # one of a's waiting calls: its client went away
        await _settle()
        assert gate.in_gate("a") == 3
        work.go["a"].set()
        work.go["b"].set()
        await first
        await asyncio.gather(*tasks, return_exceptions=True)
        assert work.log == ["a", "a", "b", "a", "b"]  # a's, b's, a's, b's: round-robin
        assert gate.in_gate("a") == gate.in_gate("b") == 0

    asyncio.run(scenario())


def test_a_call_waiting_past_its_deadline_is_refused_and_leaves_the_gate() -> None:
    async def scenario() -> None:
        gate = FairGate(slots=1, client_share=1.0, client_places=4, max_waiting=5)
        work = _Work("a", "b")
        first = asyncio.create_task(work.enter(gate, "a"))
        await _until(lambda: work.log == ["a"])
        with pytest.raises(BusyError) as late:  # the place stays taken past b's deadline
            await work.enter(gate, "b", until=time.time() + 0.2)
        assert late.value.reason == "wait" and late.value.retry_after_s >= 1
        assert gate.in_gate("b") == 0 and gate.refused == 1
        work.go["a"].set()
        work.go["b"].set()
        await first
        assert await work.enter(gate, "b", until=time.time() + 30) == "b"  # a free place
        assert work.log == ["a", "b"]

    asyncio.run(scenario())


def test_a_cancelled_caller_holds_its_place_until_its_work_ends() -> None:
    """The caller goes away (its client disconnected) while its work (a store write) runs on
    a thread: that work still takes the service process, so its place is not given on."""

    async def scenario() -> None:
        gate = FairGate(slots=1, client_share=1.0, client_places=4, max_waiting=5)
        work = _Work("a", "b")
        gone = asyncio.create_task(work.enter(gate, "a"))
        await _until(lambda: work.log == ["a"])
        gone.cancel()
        with pytest.raises(asyncio.CancelledError):
            await gone
        assert gate.in_gate("a") == 1  # its write goes on, in its place
        work.go["b"].set()
        other = asyncio.create_task(work.enter(gate, "b"))
        await _settle()
        assert work.log == ["a"]  # b waits for the place a's work still holds
        work.go["a"].set()
        assert await other == "b"
        assert work.log == ["a", "b"] and gate.in_gate("a") == gate.in_gate("b") == 0

    asyncio.run(scenario())
