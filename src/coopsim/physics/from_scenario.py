"""The MuJoCo plant of a built scenario: the robot's parameters with the scenario's
``robot:`` overrides, the world (robots at their initial poses, the desired path drawn),
and the plant over it."""

from __future__ import annotations

import numpy as np

from coopsim.physics.plant import DynamicPlant
from coopsim.physics.robot import RobotParams
from coopsim.physics.world import World, build_world


def robot_params(scenario) -> RobotParams:
    """The default robot with the scenario's ``robot:`` overrides applied (the drive is
    not a parameter of the robot's model: :func:`dynamic_plant` hands it to the plant)."""
    given = scenario.robot.model_dump(exclude={"drive"}, exclude_none=True)
    return RobotParams.from_mapping(given)


def scenario_world(built, *, draw_path: bool = True) -> World:
    """The world of ``built``: its robots at the initial poses, the floor sized to the
    poses and the desired path (drawn unless ``draw_path`` is False; see build_world)."""
    scn = built.scenario
    phys = scn.physics
    tab = built.reference_table
    path = tab.pose[:, :2] if tab is not None and tab.pose is not None else None
    return build_world(
        built.initial,
        robot_params(scn),
        scale=phys.scale,
        path=path,
        physics_step=phys.timestep,
        collide_robots=phys.collide_robots,
        draw_path=draw_path,
    )


def dynamic_plant(built, rng: np.random.Generator) -> DynamicPlant:
    """The robots of ``built`` on MuJoCo; ``rng`` draws the pose noise."""
    scn = built.scenario
    phys = scn.physics
    noise = (phys.pose_noise, phys.heading_noise)
    return DynamicPlant(
        scenario_world(built),
        built.dt,
        phys.timestep,
        pose_noise_std=noise,
        rng=rng,
        drive=scn.robot.drive,
    )
