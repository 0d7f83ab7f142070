"""The one validation mechanism: `Config` dataclasses declared with `field`, checked when built
and when loaded with `from_dict`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pytest

from arl_planner.contract.config import Config, ConfigError, field, from_dict


@dataclass(frozen=True)
class Wheel(Config):
    radius: float = field(doc="radius [m]", default=0.3, gt=0.0)
    bolts: int = field(doc="wheel bolts", default=5, ge=3, le=8)


@dataclass(frozen=True)
class Car(Config):
    name: str = field(doc="model name", nonempty=True)
    gears: tuple[float, ...] = field(doc="gear ratios", default=(3.5, 2.0), gt=0.0,
                                     nonempty=True)
    colour: str = field(doc="paint", default="red", choices=("red", "blue"))
    lanes: int | Literal["any"] = field(doc="lane count or any", default="any", ge=1)
    wheel: Wheel = field(doc="the wheels", default_factory=Wheel)
    spares: dict[str, Wheel] = field(doc="spare wheels by place", default_factory=dict)
    weights: dict[str, float] = field(doc="weight per part [kg]", default_factory=dict, ge=0.0)
    electric: bool = field(doc="battery powered", default=False)
    plate: str | None = field(doc="number plate", default=None, pattern="[A-Z]+-[0-9]+")
    odometer: float = field(doc="distance driven [km]", default=0.0, ge=0.0)

    def cross_check(self) -> None:
        if self.electric and len(self.gears) > 1:
            raise ConfigError(f"car {self.name}: an electric car has one gear, got {self.gears}")


@dataclass(frozen=True)
class Keyed(Config):
    key: str = field(doc="the entry's key")
    size: int = field(doc="size", ge=0)


@dataclass(frozen=True)
class Registry(Config):
    entries: dict[str, Keyed] = field(doc="entries by key", key_field="key")


def test_defaults_are_kept_and_validated_fields_normalised():
    car = Car(name="a")
    assert (car.gears, car.colour, car.lanes, car.wheel, car.spares) == (
        (3.5, 2.0), "red", "any", Wheel(0.3, 5), {})
    built = Car(name="b", gears=[4, np.float32(2.5)], lanes=np.int64(2), odometer=7,
                wheel={"radius": 1})
    assert built.gears == (4.0, 2.5) and type(built.gears) is tuple
    assert all(type(g) is float for g in built.gears)
    assert built.lanes == 2 and type(built.lanes) is int
    assert built.odometer == 7.0 and type(built.odometer) is float
    assert built.wheel == Wheel(radius=1.0) and type(built.wheel.radius) is float
    assert Wheel(bolts=6.0).bolts == 6 and type(Wheel(bolts=6.0).bolts) is int


@pytest.mark.parametrize(("make", "message"), [
    (lambda: Wheel(radius=0), r"^Wheel.radius: got 0, expected > 0.0$"),
    (lambda: Wheel(bolts=9), r"^Wheel.bolts: got 9, expected <= 8$"),
    (lambda: Wheel(bolts=4.5), r"^Wheel.bolts: got 4.5, expected an integer$"),
    (lambda: Wheel(bolts=True), r"^Wheel.bolts: got True, expected an integer$"),
    (lambda: Wheel(radius="big"), r"^Wheel.radius: got 'big', expected a number$"),
    (lambda: Wheel(radius=float("inf")), r"^Wheel.radius: got inf, expected a finite number$"),
    (lambda: Car(name=""), r"^Car.name: got '', expected a non-empty string$"),
    (lambda: Car(name=3), r"^Car.name: got 3, expected a string$"),
    (lambda: Car(name="a", gears=()), r"^Car.gears: got \(\), expected a non-empty list$"),
    (lambda: Car(name="a", gears=[1, -1]), r"^Car.gears\[1\]: got -1, expected > 0.0$"),
    (lambda: Car(name="a", gears=3.0), r"^Car.gears: got 3.0, expected a list$"),
    (lambda: Car(name="a", colour="green"),
     r"^Car.colour: got 'green', expected one of \['red', 'blue'\]$"),
    (lambda: Car(name="a", lanes="all"), r"Car.lanes: got 'all', expected an integer / "
                                         r"Car.lanes: got 'all', expected one of \['any'\]"),
    (lambda: Car(name="a", lanes=0), r"Car.lanes: got 0, expected >= 1"),
    (lambda: Car(name="a", wheel=3), r"^Car.wheel: got 3, expected a Wheel or a mapping"),
    (lambda: Car(name="a", wheel={"radius": -1}), r"^Car.wheel.radius: got -1, expected > 0"),
    (lambda: Car(name="a", wheel={"rim": 1}), r"^Car.wheel: unknown field\(s\) \['rim'\]"),
    (lambda: Car(name="a", spares={"boot": {"bolts": 2}}),
     r"^Car.spares.boot.bolts: got 2, expected >= 3$"),
    (lambda: Car(name="a", weights={"door": -1.0}),
     r"^Car.weights.door: got -1.0, expected >= 0.0$"),
    (lambda: Car(name="a", weights=[1.0]), r"^Car.weights: got \[1.0\], expected a mapping$"),
    (lambda: Car(name="a", electric=1), r"^Car.electric: got 1, expected true or false$"),
    (lambda: Car(name="a", plate="ab12"), r"Car.plate: got 'ab12', expected a string matching "
                                          r"'\[A-Z\]\+-\[0-9\]\+' \(number plate\)"),
    (lambda: Car(name="a", electric=True),
     r"^car a: an electric car has one gear, got \(3.5, 2.0\)$"),
])
def test_construction_validates_every_field(make, message):
    with pytest.raises(ConfigError, match=message):
        make()


def test_config_error_is_a_value_error():
    with pytest.raises(ValueError, match=r"Wheel\.radius"):
        Wheel(radius=-1.0)


def test_replace_validates_again():
    with pytest.raises(ConfigError, match=r"Wheel\.bolts: got 1"):
        dataclasses.replace(Wheel(), bolts=1)


def test_from_dict_fills_defaults_and_builds_nested_dataclasses():
    car = from_dict(Car, {"name": "x", "gears": [1], "wheel": {"bolts": 4},
                          "spares": {"boot": {}}, "electric": True}, "car.yaml")
    assert car == Car(name="x", gears=(1.0,), wheel=Wheel(bolts=4),
                      spares={"boot": Wheel()}, electric=True)


@pytest.mark.parametrize(("data", "message"), [
    ({}, r"^car.yaml: missing field\(s\) \['name'\]$"),
    ({"name": "x", "wings": 2}, r"^car.yaml: unknown field\(s\) \['wings'\]; allowed: \["),
    ({"name": "x", "wheel": {"rim": 1}}, r"^car.yaml: wheel: unknown field\(s\) \['rim'\]"),
    ({"name": "x", "wheel": [1]}, r"^car.yaml: wheel: got \[1\], expected a Wheel or a mapping"),
    ({"name": "x", "gears": [2, "low"]}, r"^car.yaml: gears\[1\]: got 'low', expected a number"),
    ({"name": "x", "spares": {"roof": {"radius": 0}}},
     r"^car.yaml: spares.roof.radius: got 0, expected > 0.0$"),
    ({"name": "x", "electric": True}, r"^car.yaml: car x: an electric car has one gear"),
    ([1, 2], r"^car.yaml: expected a mapping, got \[1, 2\]$"),
])
def test_from_dict_refuses_naming_the_place(data, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(Car, data, "car.yaml")


def test_a_mapping_can_fill_a_field_from_each_entrys_key():
    registry = from_dict(Registry, {"entries": {"a": {"size": 1}}}, "r.yaml")
    assert registry.entries == {"a": Keyed(key="a", size=1)}
    with pytest.raises(ConfigError, match=r"r.yaml: entries.a: unknown field\(s\) \['key'\]"):
        from_dict(Registry, {"entries": {"a": {"key": "b", "size": 1}}}, "r.yaml")
    with pytest.raises(ConfigError, match=r"Registry.entries.a: key is 'b', expected the entry"):
        Registry(entries={"a": Keyed(key="b", size=1)})


def test_init_false_fields_are_state_not_configuration():
    @dataclass
    class Driver(Config):
        gain: float = field(doc="gain", default=1.0, gt=0.0)
        _seen: int = dataclasses.field(default=0, init=False)

    assert Driver(gain=2).gain == 2.0 and Driver()._seen == 0
    with pytest.raises(ConfigError, match=r"unknown field\(s\) \['_seen'\]"):
        from_dict(Driver, {"_seen": 3}, "d")


def test_every_configuration_field_is_documented():
    from arl_planner.apps.model_variants import ModelConfig
    from arl_planner.contract import topics
    from arl_planner.rl.adaptive import AdaptiveConfig
    from arl_planner.rl.td3 import TD3Config
    from arl_sim_bridge import expert, scenario

    classes = [TD3Config, AdaptiveConfig, ModelConfig, expert.Idm, expert.ExpertDriver,
               topics.QosSpec, topics.TopicSpec, topics.ServiceSpec, topics.Topics,
               *(getattr(scenario, n) for n in dir(scenario) if n.endswith("Config")
                 and n != "Config")]
    for cls in classes:
        assert issubclass(cls, Config), cls
        for f in dataclasses.fields(cls):
            assert not f.init or f.metadata.get("doc"), f"{cls.__name__}.{f.name}"
