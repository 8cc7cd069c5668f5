"""Who may do what on the rig's router: the one table its access control is made from.

The router denies by default. Each Zenoh user (one per service, plus ``operator`` and
``laptop`` for people) is allowed exactly the messages it sends: puts on its outputs,
subscriptions to its inputs, its queries and queryables, and the liveliness token of its own
service only, so nobody else can hold ``alive/planner`` and mask a dead planner from the
bridge's dead-man stop. What the router delivers *to* a client (egress) is not filtered: a
subscription that ingress allowed must receive its data. ``deploy/zenoh/router.json5`` holds
the output of ``access_control()``; a test keeps the two equal
(``python -m common.access`` prints the section).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from common.keys import ROOT, TOPICS

#: every message kind Zenoh's access control filters (Zenoh 1.x names)
KINDS = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
         "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
EVERYTHING = "**"


@dataclass(frozen=True)
class Grant:
    """What one user may send into the router. Topics are names of ``common.keys.TOPICS`` (for
    any robot id); ``info`` means the user's own ``info/<service>`` key."""

    user: str
    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()     # EVERYTHING: every key of every robot
    query: tuple[str, ...] = ()
    queryable: tuple[str, ...] = ()     # replies to these queries too
    token: str = ""                     # the service whose alive/<service> token it holds
    watch_alive: bool = False           # liveliness subscriptions and queries on alive/*

    def key_exprs(self, topics: tuple[str, ...]) -> list[str]:
        out = []
        for t in topics:
            if t == EVERYTHING:
                out.append(f"{ROOT}/**")
            elif t == "info":
                out.append(f"{ROOT}/*/info/{self.token}")
            else:
                if t not in TOPICS:
                    raise KeyError(f"grant of {self.user!r} names unknown topic {t!r}")
                out.append(f"{ROOT}/*/{t}")
        return out

    def allowed(self) -> dict[str, list[str]]:
        """message kind -> the key expressions this user may send it on."""
        alive = [f"{ROOT}/*/alive/*"] if self.watch_alive else []
        return {k: v for k, v in {
            "put": self.key_exprs(self.put),
            "declare_subscriber": self.key_exprs(self.subscribe),
            "query": self.key_exprs(self.query),
            "declare_queryable": self.key_exprs(self.queryable),
            "reply": self.key_exprs(self.queryable),
            "liveliness_token": [f"{ROOT}/*/alive/{self.token}"] if self.token else [],
            "declare_liveliness_subscriber": alive,
            "liveliness_query": alive,
        }.items() if v}


def _service(name: str, *, put: tuple[str, ...] = (), **kw) -> Grant:
    """A service: its outputs, its ``info`` key and its own liveliness token."""
    return Grant(name, put=(*put, "info"), token=name, **kw)


_READ_ALL = dict(subscribe=(EVERYTHING,), query=("map/snapshot", "cmd/estop"), watch_alive=True)

GRANTS: tuple[Grant, ...] = (
    _service("bridge", put=("camera/rgbd", "robot/tof", "robot/state", "cmd/status", "sim/truth"),
             subscribe=("cmd/action", "cmd/estop"), query=("cmd/estop",), watch_alive=True),
    _service("slam", put=("slam/pose", "slam/trajectory"), subscribe=("camera/rgbd", "robot/state", "robot/tof")),
    _service("segmenter", put=("semantics/labels",), subscribe=("camera/rgbd",)),
    _service("mapper", put=("map/delta",), queryable=("map/snapshot",),
             subscribe=("camera/rgbd", "slam/pose", "semantics/labels", "slam/trajectory")),
    _service("detector", put=("semantics/detections", "semantics/pests"),
             subscribe=("camera/rgbd", "slam/pose", "slam/trajectory")),
    _service("planner", put=("cmd/action", "planner/plan", "planner/status"),
             subscribe=("slam/pose", "map/delta", "planner/goal", "cmd/status"), query=("map/snapshot",)),
    # people: a laptop reads everything and writes nothing; the operator also sets goals and
    # engages and releases the e-stop
    Grant("laptop", **_READ_ALL),
    Grant("operator", put=("planner/goal", "cmd/estop"), **_READ_ALL),
    # the router's own identity towards other routers: nothing to send
    Grant("router"),
)


def users() -> list[str]:
    return [g.user for g in GRANTS]


def grant(user: str) -> Grant:
    for g in GRANTS:
        if g.user == user:
            return g
    raise KeyError(f"no grant for user {user!r} (users: {', '.join(users())})")


def access_control() -> dict:
    """The ``access_control`` section of the router's config, made from ``GRANTS``."""
    rules: list[dict] = [{"id": "deliver", "permission": "allow", "flows": ["egress"],
                          "messages": list(KINDS), "key_exprs": [f"{ROOT}/**"]}]
    policies: list[dict] = [{"rules": ["deliver"], "subjects": ["everyone"]}]
    subjects: list[dict] = [{"id": "everyone", "usernames": users()}]
    for g in GRANTS:
        ids = []
        for kind, exprs in g.allowed().items():
            rid = f"{g.user}-{kind}"
            rules.append({"id": rid, "permission": "allow", "flows": ["ingress"], "messages": [kind],
                          "key_exprs": exprs})
            ids.append(rid)
        subjects.append({"id": g.user, "usernames": [g.user]})
        if ids:
            policies.append({"rules": ids, "subjects": [g.user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _json5_obj(d: dict) -> str:
    return "{ " + ", ".join(f"{k}: {json.dumps(v)}" for k, v in d.items()) + " }"


def json5_section() -> str:
    """``access_control()`` in the config file's own compact style (one rule a line)."""
    acl = access_control()
    lines = ["  access_control: {", f'    enabled: {json.dumps(acl["enabled"])},',
             f'    default_permission: {json.dumps(acl["default_permission"])},']
    for name in ("rules", "subjects", "policies"):
        lines += [f"    {name}: [", *(f"      {_json5_obj(x)}," for x in acl[name]), "    ],"]
    lines.append("  },")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(json5_section(), end="")
