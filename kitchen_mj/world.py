"""The kitchen as data: the object catalog (ids, names, affordances) and the compiled MJCF model.

Object ids are a public contract (see DESIGN.md): 1..N, stable across episodes, processes and
runs; 0 means "no object". The order of ``OBJECTS`` is that contract, so append, never reorder.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from kitchen_mj import rendering  # noqa: F401  (chooses the GL backend before mujoco is imported)

import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
MJCF_DIR = ROOT / "mjcf"
ASSETS_DIR = ROOT / "assets"
SCENE_XML = MJCF_DIR / "kitchen.xml"

NAV_ACTIONS = (
    "move_forward", "move_back", "move_left", "move_right",
    "turn_left", "turn_right", "look_up", "look_down",
)
INTERACTIONS = ("pickup", "place", "slice", "toggle_on", "toggle_off", "turn_on", "turn_off")
NUM_NAV = len(NAV_ACTIONS)

# Affordances: what an interaction needs of its object.
PICKUP = "pickup"          # can be picked up and carried
RECEPTACLE = "receptacle"  # a held object can be placed in/on it
SLICEABLE = "sliceable"    # becomes its slices when sliced with a cutter in hand
CUTTER = "cutter"          # held, it lets the agent slice
TOGGLE = "toggle"          # toggle on / toggle off
TURN = "turn"              # turn on / turn off


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One interactable object instance of the kitchen."""

    id: int
    name: str
    kind: str  # food | utensil | tableware | receptacle | appliance
    affordances: frozenset[str]
    bodies: tuple[str, ...]  # MJCF bodies whose geoms belong to it (all, or those with a prefix)
    geom_prefixes: tuple[str, ...] = ()  # when set, only geoms with these name prefixes belong
    region: str | None = None  # box site: where things placed in it rest ("in" for success checks)
    surface: bool = False  # a wide top: things go where the agent looks (counter, table)
    state_geoms: tuple[str, ...] = ()  # geoms whose look shows an on/off state
    sliced_body: str | None = None

    def has(self, affordance: str) -> bool:
        return affordance in self.affordances


def _food(i, name):
    return ObjectSpec(i, name, "food", frozenset({PICKUP, SLICEABLE}), (name, f"{name}_sliced"),
                      sliced_body=f"{name}_sliced")


def _thing(i, name, kind, *extra, region=None):
    return ObjectSpec(i, name, kind, frozenset({PICKUP, *extra}), (name,), region=region)


def _burner(i, where):
    return ObjectSpec(i, f"stove_burner_{where}", "appliance", frozenset({TURN}), ("stove",),
                      geom_prefixes=(f"stove_burner_{where}", f"stove_knob_{where}"),
                      state_geoms=(f"stove_burner_{where}_glow", f"stove_knob_{where}_visual"))


OBJECTS: tuple[ObjectSpec, ...] = (
    _food(1, "apple"),
    _food(2, "bread"),
    _food(3, "tomato"),
    _food(4, "potato"),
    _food(5, "lettuce"),
    _thing(6, "spoon", "utensil"),
    _thing(7, "fork", "utensil"),
    _thing(8, "spatula", "utensil"),
    _thing(9, "knife", "utensil", CUTTER),
    _thing(10, "butterknife", "utensil", CUTTER),
    _thing(11, "plate", "tableware", RECEPTACLE, region="plate_region"),
    _thing(12, "pot", "tableware", RECEPTACLE, region="pot_region"),
    _thing(13, "pan", "tableware", RECEPTACLE, region="pan_region"),
    _thing(14, "salt_shaker", "tableware"),
    _thing(15, "pepper_shaker", "tableware"),
    _thing(16, "mug", "tableware"),
    ObjectSpec(17, "sink", "receptacle", frozenset({RECEPTACLE}), ("sink",), region="sink_region"),
    ObjectSpec(18, "faucet", "appliance", frozenset({TOGGLE}), ("faucet",), state_geoms=("faucet_water",)),
    _burner(19, "front_left"),
    _burner(20, "front_right"),
    _burner(21, "back_left"),
    _burner(22, "back_right"),
    ObjectSpec(23, "microwave", "appliance", frozenset({TURN}), ("microwave",), state_geoms=("microwave_light", "microwave_window_visual")),
    ObjectSpec(24, "toaster", "appliance", frozenset({TURN}), ("toaster",), state_geoms=("toaster_slots_glow",)),
    ObjectSpec(25, "coffee_machine", "appliance", frozenset({TOGGLE}), ("coffee_machine",),
               state_geoms=("coffee_machine_led", "coffee_machine_display")),
    ObjectSpec(26, "lamp", "appliance", frozenset({TOGGLE}), ("lamp",), state_geoms=("lamp_shade", "lamp_bulb")),
    ObjectSpec(27, "counter", "receptacle", frozenset({RECEPTACLE}),
               ("counter_back_left", "counter_back_middle", "counter_back_right", "counter_left"),
               surface=True),
    ObjectSpec(28, "table", "receptacle", frozenset({RECEPTACLE}), ("table",), region="table_region",
               surface=True),
    ObjectSpec(29, "trashcan", "receptacle", frozenset({RECEPTACLE}), ("trashcan",), region="trashcan_region"),
)

NUM_OBJECTS = len(OBJECTS)
NUM_ACTIONS = NUM_NAV + len(INTERACTIONS) * NUM_OBJECTS
MAX_VISIBLE = NUM_OBJECTS  # length of the observation's id vector: every object can be listed
OBJECT_IDS = {o.name: o.id for o in OBJECTS}


def object_by_name(name: str) -> ObjectSpec:
    try:
        return OBJECTS[OBJECT_IDS[name] - 1]
    except KeyError:
        raise ValueError(f"unknown object {name!r}; known: {', '.join(OBJECT_IDS)}") from None


def action_index(interaction: str, obj: "str | int | np.integer") -> int:
    """Index of an interaction action: 8 + b * N + (o - 1)."""
    if interaction not in INTERACTIONS:
        raise ValueError(f"unknown interaction {interaction!r}; known: {', '.join(INTERACTIONS)}")
    if isinstance(obj, (bool, np.bool_)) or not isinstance(obj, (str, int, np.integer)):
        raise TypeError(f"object must be a name or an integer id 1..{NUM_OBJECTS}, got {obj!r}")
    oid = object_by_name(obj).id if isinstance(obj, str) else int(obj)  # numpy ids, as in observations
    if not 1 <= oid <= NUM_OBJECTS:
        raise ValueError(f"object id {oid} out of range 1..{NUM_OBJECTS}")
    return NUM_NAV + INTERACTIONS.index(interaction) * NUM_OBJECTS + (oid - 1)


def describe_action(a: int) -> str:
    """Readable name of an action index, e.g. 'move_forward' or 'pickup(apple)'."""
    if 0 <= a < NUM_NAV:
        return NAV_ACTIONS[a]
    b, o = divmod(a - NUM_NAV, NUM_OBJECTS)
    return f"{INTERACTIONS[b]}({OBJECTS[o].name})"


class KitchenModelError(ValueError):
    """The MJCF scene or one of its asset files is missing or cannot be compiled."""


def _referenced_files(xml: Path, assets: Path, seen: set[Path] | None = None) -> list[Path]:
    """Every file the scene includes or loads, recursively (to name a missing one clearly)."""
    import xml.etree.ElementTree as ET

    seen = set() if seen is None else seen
    out: list[Path] = []
    try:
        tree = ET.parse(xml)
    except FileNotFoundError:
        raise KitchenModelError(f"MJCF file not found: {xml}") from None
    except ET.ParseError as e:
        raise KitchenModelError(f"MJCF file {xml} is not valid XML: {e}") from None
    for el in tree.iter():
        f = el.get("file")
        if f is None:
            continue
        if el.tag == "include":
            p = (xml.parent / f).resolve()
            if p not in seen:
                seen.add(p)
                out.append(p)
                out.extend(_referenced_files(p, assets, seen))
        elif el.tag == "mesh":
            out.append((assets / "meshes" / f).resolve())
        elif el.tag == "texture":
            out.append((assets / "textures" / f).resolve())
    return out


def load_model(path: str | os.PathLike | None = None) -> mujoco.MjModel:
    """Compile the kitchen. A missing or corrupt file raises KitchenModelError naming the file."""
    path = Path(path) if path is not None else SCENE_XML
    # the compiler's meshdir/texturedir point at ../assets from the mjcf folder
    assets = path.resolve().parent.parent / "assets"
    for f in [path, *_referenced_files(path, assets)]:
        if not f.is_file():
            raise KitchenModelError(
                f"kitchen file missing: {f} (meshes and textures are made by scripts/build_assets.py)")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:
        raise KitchenModelError(f"could not compile the kitchen from {path}: {e}") from None
