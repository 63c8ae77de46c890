"""The gripper's contact force on each object, against a closed form: a box resting on another."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import AddCompliantHydroelasticProperties, Box, ProximityProperties, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from maples_drake.systems.contact_monitor import GripperContactForces

SIDE = 0.05


def stack(contact_model: str, top_mass: float):
    """A 'gripper' box (a ball with point contact) of ``top_mass`` kg resting on an 'object' box
    welded to the world."""
    builder = DiagramBuilder()
    config = MultibodyPlantConfig(
        time_step=0.005,
        contact_model=contact_model,
        discrete_contact_approximation="lagged",
        use_sampled_output_ports=True,
    )
    plant, scene_graph = AddMultibodyPlant(config, builder)
    friction = CoulombFriction(0.5, 0.5)
    props = ProximityProperties()
    AddCompliantHydroelasticProperties(0.01, 1e6, props)
    props.AddProperty("material", "hunt_crossley_dissipation", 50.0)
    props.AddProperty("material", "coulomb_friction", friction)
    bodies = []
    for k, (name, mass) in enumerate((("object", 0.1), ("gripper", top_mass))):
        inertia = SpatialInertia(mass, np.zeros(3), UnitInertia.SolidBox(SIDE, SIDE, SIDE))
        body = plant.AddRigidBody(name, inertia)
        shape = Box(SIDE, SIDE, SIDE)
        if name == "gripper" and contact_model == "point":  # one point pair: a ball on the box
            shape = Sphere(SIDE / 2)
        plant.RegisterCollisionGeometry(body, RigidTransform(), shape, name, props)
        pose = RigidTransform([0, 0, SIDE / 2 + k * SIDE])
        if name == "object":  # the object stands welded to the world; the gripper rests on it
            plant.WeldFrames(plant.world_frame(), body.body_frame(), pose)
        else:
            plant.SetDefaultFloatingBaseBodyPose(body, pose)
        bodies.append(body)
    plant.Finalize()
    dut = builder.AddSystem(
        GripperContactForces(
            plant=plant,
            gripper_bodies=[int(bodies[1].index())],
            object_bodies=[int(bodies[0].index())],
        )
    )
    builder.Connect(plant.get_contact_results_output_port(), dut.GetInputPort("contact_results"))
    diagram = builder.Build()
    return diagram, dut, plant


@pytest.mark.parametrize("contact_model", ["hydroelastic_with_fallback", "point"])
def test_the_force_on_the_object_is_the_weight_resting_on_it(contact_model):
    top_mass = 0.4
    diagram, dut, plant = stack(contact_model, top_mass)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(1.0)
    context = dut.GetMyContextFromRoot(simulator.get_context())
    force = dut.GetOutputPort("forces").Eval(context)[0]
    g = np.linalg.norm(plant.gravity_field().gravity_vector())
    assert force == pytest.approx(top_mass * g, rel=0.02)
