"""One state of a chain whose off-chain joints are held at positions that change while it runs.

    from ledyn_ros.dynamics import load_model
    from ledyn_ros.dynamics.held import HeldChain
    chain = load_model(urdf, tip="tool0")          # off-chain joints folded at chain.locked
    tree = load_model(urdf)                        # the same description, the whole tree
    arm = HeldChain(chain, tree)
    arm.hold([("finger_joint", 0.03)])              # the latest measured positions of held joints
    arm.total(q, qd, qdd); arm.split(q, qd, qdd)   # as OneState, for the chain's joints

A chain model folds what hangs off it at fixed positions (``model.locked``) into constants of its
kernels, so a held joint that moves (a gripper opening) would need a new kernel. Here the same
torques come from the tree's kernel: the chain's joints get the state given, every other joint of
the tree its held position with zero velocity and acceleration -- rigid, as folding assumes -- and
only the chain's joints' forces are returned. Joints hanging off the root's fixed part move nothing
the chain carries; their forces are dropped with the rest. Equal to the chain model's at the same
held positions to rounding (``test/test_urdf_robots.py``).
"""
from __future__ import annotations

import math

from .errors import ModelError
from .one_state import OneState, Parts


def paper_payload_as_rigid(chain, mass: float) -> tuple:
    """The report's eq. 18 load on ``chain``'s last link as the rigid body it adds: J_n' =
    (m_n + m)/m_n · J_n = J_n + (m/m_n)·J_n, and (m/m_n)·J_n is the pseudo-inertia of mass m at the
    last link's COM with inertia (m/m_n)·I_n. Returns (com, inertia) in the last link's frame, for
    ``with_payload(mass, com, inertia)`` on a model that has that link in another form (the tree)."""
    last = chain.bare_links[-1]
    return last.com, last.inertia * (mass / last.mass)


class HeldChain:
    """:class:`OneState` of ``chain`` (a URDF chain model) computed on ``tree`` (the tree it was
    taken from, any payload already on it)."""

    def __init__(self, chain, tree):
        slot = {nm: i for i, nm in enumerate(tree.joint_names)}
        missing = [nm for nm in chain.joint_names if nm not in slot]
        if missing:
            raise ModelError(f"the tree '{tree.name}' lacks the chain's joints {missing}", source=tree.source)
        self.chain, self.tree = chain, tree
        self.n = chain.n
        self._dyn = OneState(tree)
        self._slots = tuple(slot[nm] for nm in chain.joint_names)
        on_chain = set(chain.joint_names)
        self.held_names = tuple(nm for nm in tree.joint_names if nm not in on_chain)
        self._held_slot = {nm: slot[nm] for nm in self.held_names}
        self._q = [0.0] * tree.n
        for nm in self.held_names:
            self._q[slot[nm]] = float(chain.locked.get(nm, 0.0))
        self._zero = (0.0,) * tree.n

    def held(self) -> dict:
        """The held joints and their positions now."""
        return {nm: self._q[s] for nm, s in self._held_slot.items()}

    def hold(self, positions) -> None:
        """Hold joints at new positions: (name, position) pairs; names that are no held joint and
        values that are not finite are ignored (the previous position stays)."""
        for nm, x in positions:
            s = self._held_slot.get(nm)
            if s is not None and math.isfinite(x):
                self._q[s] = float(x)

    def _full(self, q, qd, qdd):
        fq, fqd, fqdd = list(self._q), list(self._zero), list(self._zero)
        for k, s in enumerate(self._slots):
            fq[s], fqd[s], fqdd[s] = q[k], qd[k], qdd[k]
        return fq, fqd, fqdd

    def total(self, q, qd, qdd) -> tuple:
        t = self._dyn.total(*self._full(q, qd, qdd))
        return tuple(t[s] for s in self._slots)

    def split(self, q, qd, qdd) -> Parts:
        parts = self._dyn.split(*self._full(q, qd, qdd))
        return Parts(*(tuple(p[s] for s in self._slots) for p in parts))

    def compile(self) -> str:
        return self._dyn.compile()

    @property
    def compiled(self) -> bool:
        return self._dyn.compiled

    @property
    def status(self) -> str:
        return self._dyn.status
