"""The HAL registry picks backends by name; entry points let other packages register."""

import pytest

import hal
from hal import HalConfigError, HalStateError


def test_embedded_backend_is_found_through_its_entry_point():
    assert "embedded" in hal.available()
    cls = hal.backend_class("embedded")
    assert cls.name == "embedded" and cls.lockstep


def test_unknown_backend_names_the_alternatives():
    with pytest.raises(HalConfigError, match="unknown HAL backend 'nope'.*embedded"):
        hal.create("nope", ["x"], {}, 1e-3)


def test_a_name_cannot_be_taken_twice():
    class A(hal.HalBackend):
        name = "dup-test"
        open = read = write = safe = close = calibration = lambda *a: None

    class B(A):
        pass

    hal.register("dup-test", A)
    hal.register("dup-test", A)  # same class again is harmless
    with pytest.raises(HalConfigError, match="already taken"):
        hal.register("dup-test", B)


def test_lifecycle_errors_are_typed():
    b = hal.create("embedded", ["x", "y"], {"seed": 3}, 1e-3)
    with pytest.raises(HalStateError):
        b.read()
    with b:
        s = b.read()
        assert [x.axis for x in s] == ["x", "y"] and all(x.valid for x in s)
    b.close()  # idempotent
