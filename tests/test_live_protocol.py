"""Live protocol: messages parse into dataclasses, and every malformed one fails with an error naming the
field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jlm_env.live.protocol import Frame, Hello, ProtocolError, Reset, frame_message, parse_message, seq_of

POSE = {"position": [0.0, 1.6, 0.0], "orientation": [0.0, 0.0, 0.0, 1.0]}


def frame(**changes) -> dict:
    msg = {
        "type": "frame",
        "seq": 7,
        "time": 12.5,
        "head": dict(POSE),
        "left": dict(POSE),
        "right": dict(POSE),
    }
    msg.update(changes)
    return msg


def test_a_frame_parses():
    msg = parse_message(json.dumps(frame(left={"tracked": False})))
    assert isinstance(msg, Frame) and msg.seq == 7 and msg.time == 12.5
    assert np.allclose(msg.head.position, [0, 1.6, 0]) and msg.head.tracked
    assert not msg.left.tracked and msg.left.position is None
    assert parse_message('{"type": "hello", "convention": "unity"}') == Hello("unity")
    assert isinstance(parse_message('{"type": "reset"}'), Reset)


def test_frame_message_round_trip():
    text = frame_message(
        3.25, {"head": ([1, 2, 3], [0, 0, 0, 1]), "left": None, "right": ([0, 0, 0], [1, 0, 0, 0])}, 4
    )
    msg = parse_message(text)
    assert msg.seq == 4 and not msg.left.tracked and np.allclose(msg.right.orientation, [1, 0, 0, 0])


def test_orientation_is_normalised_within_tolerance():
    msg = parse_message(json.dumps(frame(head={"position": [0, 0, 0], "orientation": [0, 0, 0, 1.05]})))
    assert np.allclose(msg.head.orientation, [0, 0, 0, 1])


#: (message, words the error must contain): the malformed-input cases of docs/live.md.
MALFORMED = [
    ("not json {", "not JSON"),
    ("[1, 2, 3]", "expected a JSON object"),
    ('{"type": "dance"}', "field 'type'"),
    ('{"seq": 1}', "field 'type'"),
    (json.dumps(frame(head=None) | {"head": None}), "frame.head: expected an object"),
    (json.dumps({k: v for k, v in frame().items() if k != "right"}), "missing field 'right'"),
    (json.dumps(frame(time="soon")), "frame.time: expected a number"),
    (json.dumps(frame(time=True)), "frame.time: expected a number"),
    (json.dumps(frame(seq="seven")), "frame.seq: expected an integer"),
    (
        json.dumps(frame(head={"position": [0, 1], "orientation": [0, 0, 0, 1]})),
        "frame.head.position: expected 3",
    ),
    (
        json.dumps(frame(left={"position": [0, 0, 0], "orientation": [0, 0, 1]})),
        "frame.left.orientation: expected 4",
    ),
    (json.dumps(frame(right={"position": [0, 0, 0], "orientation": [0, 0, 0, 0]})), "quaternion norm 0"),
    (
        json.dumps(frame(right={"position": [0, "x", 0], "orientation": [0, 0, 0, 1]})),
        "frame.right.position[1]",
    ),
    (json.dumps(frame(left={"tracked": "yes"})), "frame.left.tracked: expected true or false"),
    (json.dumps(frame(left={"tracked": True})), "frame.left: missing field 'position'"),
    (json.dumps(frame(head={"tracked": False})), "frame.head: unknown field 'tracked'"),
    (json.dumps(frame(lefthand=POSE)), "frame: unknown field 'lefthand'"),
    (json.dumps(frame()).replace("12.5", "NaN"), "non-finite number NaN"),
    (json.dumps(frame()).replace("12.5", "1e999"), "frame.time: expected a finite number"),
    ('{"type": "hello", "convention": 3}', "hello.convention: expected a name"),
    ('{"type": "hello", "protocol": 2}', "hello.protocol: this server speaks version 1"),
    (b"\x00\x01", "binary message"),
]


@pytest.mark.parametrize(("text", "words"), MALFORMED)
def test_malformed_messages_name_the_field(text, words):
    with pytest.raises(ProtocolError, match=None) as err:
        parse_message(text)
    assert words in str(err.value), str(err.value)


def test_seq_of_tags_errors_when_it_can():
    assert seq_of(json.dumps(frame(time="soon"))) == 7
    assert seq_of("not json") is None and seq_of("[1]") is None
