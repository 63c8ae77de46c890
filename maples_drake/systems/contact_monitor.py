"""The contact force between the gripper and each object, from the plant's contact results."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import BasicVector, Context, LeafSystem


class GripperContactForces(LeafSystem):
    """Per object, the magnitude of the contact force (N) that the gripper's bodies exert on it.

    Input ``contact_results``: the plant's (``MultibodyPlant.get_contact_results_output_port()``).
    Output ``forces`` (B, N): for object b, the sum of the magnitudes of the forces of every
    contact between one of ``gripper_bodies`` and ``object_bodies[b]`` (hydroelastic and point
    contacts; two fingers squeezing an object add up rather than cancel). The block reads the plant only when built (which collision geometry belongs to
    which body); it has no state.

    .. pydrake_system::
        name: GripperContactForces
        input_ports:
        - contact_results
        output_ports:
        - forces
    """

    def __init__(
        self, *, plant: MultibodyPlant, gripper_bodies: list[int], object_bodies: list[int]
    ):
        super().__init__()
        self._gripper = {int(b) for b in gripper_bodies}
        self._objects = [int(b) for b in object_bodies]
        self._slot = {body: k for k, body in enumerate(self._objects)}
        self._body_of: dict[int, int] = {}  # geometry id (as int) -> body index
        for index in range(plant.num_bodies()):
            body = plant.get_body(type(plant.world_body().index())(index))
            for geometry in plant.GetCollisionGeometriesForBody(body):
                self._body_of[geometry.get_value()] = index
        self._results = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults())
        )
        self.DeclareVectorOutputPort("forces", len(self._objects), self._calc_forces)

    def _object_of(self, a: int, b: int) -> int | None:
        """The object slot of a gripper–object pair of bodies, else None."""
        if a in self._gripper and b in self._slot:
            return self._slot[b]
        if b in self._gripper and a in self._slot:
            return self._slot[a]
        return None

    def _calc_forces(self, context: Context, output: BasicVector) -> None:
        results: ContactResults = self._results.Eval(context)
        totals = np.zeros(len(self._objects))
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            a = self._body_of.get(surface.id_M().get_value())
            b = self._body_of.get(surface.id_N().get_value())
            slot = None if a is None or b is None else self._object_of(a, b)
            if slot is not None:
                totals[slot] += np.linalg.norm(info.F_Ac_W().translational())
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            slot = self._object_of(int(info.bodyA_index()), int(info.bodyB_index()))
            if slot is not None:
                totals[slot] += np.linalg.norm(info.contact_force())
        output.SetFromVector(totals)
