"""The paper's 35 task types as rows of one registry, with subgoals and success from physical state.

A task type is a verb and its object arguments: ``pickup X``, ``place X in Y`` (pick up X, then
place it in Y) and ``slice X with Y`` (pick up the cutter Y, then slice X). Its ``tag`` says where
it sits in the generalisation protocol: ``pickup`` and ``seen`` types are trained on (four of
their five descriptions), ``obj_obj`` and ``task_obj`` types are only ever evaluated.
"""

from __future__ import annotations

import dataclasses

from kitchen_mj.world import object_by_name


@dataclasses.dataclass(frozen=True)
class TaskType:
    name: str
    kind: str  # pickup | place | slice
    obj: str  # X
    target: str | None  # Y: the receptacle (place) or the cutter (slice)
    tag: str  # pickup | seen | obj_obj | task_obj

    @property
    def subgoals(self) -> tuple[tuple[str, str], ...]:
        """(interaction, object) pairs in order; each is one rewarded object interaction."""
        if self.kind == "pickup":
            return (("pickup", self.obj),)
        if self.kind == "place":
            return (("pickup", self.obj), ("place", self.target))
        return (("pickup", self.target), ("slice", self.obj))

    @property
    def num_subgoals(self) -> int:
        return len(self.subgoals)

    @property
    def home_split(self) -> str:
        """The split whose descriptions of this task an agent trains on or is tested with:
        ``train`` for pickup and seen tasks, else the unseen task's own split."""
        return "train" if self.tag in ("pickup", "seen") else self.tag

    def progress(self, sim) -> int:
        """How many subgoals the physical state satisfies now, in order (not the action history)."""
        x = object_by_name(self.obj).id
        if self.kind == "pickup":
            return int(sim.held == x)
        y = object_by_name(self.target).id
        if self.kind == "place":
            if sim.is_in(x, y):
                return 2
            return int(sim.held == x)
        if sim.sliced_with.get(x) == y:
            return 2
        return int(sim.held == y)

    def success(self, sim) -> bool:
        return self.progress(sim) == self.num_subgoals


def _rows():
    rows = [TaskType(f"pickup {x}", "pickup", x, None, "pickup")
            for x in ("apple", "bread", "tomato", "potato", "lettuce", "spoon", "knife", "butterknife", "plate", "pot")]
    table = {
        "seen": ["place apple in plate", "place butterknife in plate", "place spoon in plate",
                 "place butterknife in pan", "place potato in pan", "place spoon in pan", "place apple in pot",
                 "place butterknife in pot", "place potato in pot", "slice apple with knife",
                 "slice tomato with knife", "slice bread with knife", "slice apple with butterknife",
                 "slice potato with butterknife", "slice bread with butterknife"],
        "obj_obj": ["place potato in plate", "place apple in pan", "place spoon in pot", "slice potato with knife",
                    "slice tomato with butterknife"],
        "task_obj": ["place knife in plate", "place knife in pan", "place knife in pot", "slice lettuce with knife",
                     "slice lettuce with butterknife"],
    }
    for tag, names in table.items():
        for n in names:
            verb, x, _, y = n.split()
            rows.append(TaskType(n, verb, x, y, tag))
    return tuple(rows)


TASKS: tuple[TaskType, ...] = _rows()
TASKS_BY_NAME = {t.name: t for t in TASKS}
TAGS = ("pickup", "seen", "obj_obj", "task_obj")
GROUPS = {"pickup": ("pickup",), "place_slice": ("seen", "obj_obj", "task_obj"), "all": TAGS}
# which task tags each description split can serve
SPLIT_TAGS = {"train": ("pickup", "seen"), "unseen_desc": ("pickup", "seen"),
              "obj_obj": ("obj_obj",), "task_obj": ("task_obj",)}


def get_task(name: str) -> TaskType:
    try:
        return TASKS_BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; the 35 task types are: {', '.join(TASKS_BY_NAME)}") from None


def select(split: str, tasks=None) -> tuple[TaskType, ...]:
    """The task types an env of this split samples from, optionally restricted by `tasks`
    (a group name: 'pickup', 'place_slice', 'all'; or a list of task names)."""
    if split not in SPLIT_TAGS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLIT_TAGS)}")
    rows = [t for t in TASKS if t.tag in SPLIT_TAGS[split]]
    if tasks is None:
        return tuple(rows)
    if isinstance(tasks, str):
        if tasks not in GROUPS:
            if tasks in TASKS_BY_NAME:
                tasks = [tasks]
            else:
                raise ValueError(f"unknown task group {tasks!r}; groups: {', '.join(GROUPS)} (or a list of task names)")
        else:
            rows = [t for t in rows if t.tag in GROUPS[tasks]]
            if not rows:
                raise ValueError(f"split {split!r} has no task of group {tasks!r}")
            return tuple(rows)
    names = [get_task(n).name for n in tasks]
    chosen = [t for t in rows if t.name in names]
    missing = sorted(set(names) - {t.name for t in chosen})
    if missing:
        raise ValueError(f"task(s) {', '.join(missing)} have no descriptions in split {split!r} "
                         f"(split {split!r} serves tags {', '.join(SPLIT_TAGS[split])})")
    return tuple(chosen)
