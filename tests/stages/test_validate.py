import pytest

from stages import validate as v
from stages.validate import OptionError


@pytest.mark.parametrize("call, message", [
    (lambda: v.number("a", name="tau"), "option 'tau' must be a number, got 'a'"),
    (lambda: v.number(True, name="tau"), "option 'tau' must be a number, got True"),
    (lambda: v.number(float("nan"), name="tau"), "option 'tau' must be finite, got nan"),
    (lambda: v.number(0, name="tau", min=0, min_exclusive=True), "option 'tau' must be > 0, got 0"),
    (lambda: v.number(-1, name="x", min=0), "option 'x' must be >= 0, got -1"),
    (lambda: v.number(30, name="x", max=20), "option 'x' must be <= 20, got 30"),
    (lambda: v.integer(1.5, name="ring_width"), "option 'ring_width' must be an integer, got 1.5"),
    (lambda: v.integer(0, name="ring_width", min=1), "option 'ring_width' must be >= 1, got 0"),
    (lambda: v.choice("meen", ("mean", "median"), name="aggregate"),
     "option 'aggregate' must be one of 'mean', 'median', got 'meen' (did you mean 'mean'?)"),
    (lambda: v.auto_or(lambda x, *, name: v.number(x, name=name))("big", name="cell_size"),
     "option 'cell_size' must be a number, got 'big' (or \"auto\")"),
    (lambda: v.none_or(lambda x, *, name: v.number(x, name=name))("x", name="max_area"),
     "option 'max_area' must be a number, got 'x' (or \"none\")"),
    (lambda: v.vector3([0, 0], name="frame"), "option 'frame' must be a list of 3 numbers, got [0, 0]"),
    (lambda: v.vector3([0, 0, 0], name="frame"), "option 'frame' must be a finite non-zero vector, got [0, 0, 0]"),
    (lambda: v.list_of(lambda x, *, name: v.choice(x, ("ply",), name=name))(["obj"], name="formats"),
     "option 'formats[0]' must be one of 'ply', got 'obj'"),
    (lambda: v.list_of(lambda x, *, name: x, min_len=1)([], name="formats"),
     "option 'formats' must have at least 1 item(s)"),
    (lambda: v.boolean("yes", name="preview"), "option 'preview' must be true or false, got 'yes'"),
])
def test_messages(call, message):
    with pytest.raises(OptionError) as info:
        call()
    assert str(info.value) == message


def test_accepts_and_coerces():
    assert v.integer(3.0, name="k") == 3
    assert v.auto_or(lambda x, *, name: v.number(x, name=name))("auto", name="c") == "auto"
    assert v.none_or(lambda x, *, name: v.number(x, name=name))("none", name="c") is None
    assert v.vector3([0, 0, 2], name="f") == [0.0, 0.0, 2.0]
