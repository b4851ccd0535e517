"""RealAnt as a PyBullet multibody, built in code from its measured dimensions.

The model is written here rather than loaded from a URDF so that its
dimensions and the marker board on its back come from one place: the
numbers below, and `realant_bringup.boards`. Frames follow REP 103: the torso
frame has its origin at the centre of the torso, x forward (between legs 1
and 4), z up.

Layout, seen from above (legs at ±45° and ±135°, see robot_spec):

        leg 2  \\   / leg 1
                [torso]   --> x (forward)
        leg 3  /   \\ leg 4

Each leg: a hip servo on the torso's rim turns a short hip link about z; an
ankle servo at the hip link's end turns the long lower leg about the
horizontal axis across the leg. A small sphere at the lower leg's end is the
foot. Visual shapes are plain boxes: the CPU renderer's cost grows with the
scene's triangles (see DESIGN.md), and the camera only needs the board.
"""
import math
from dataclasses import dataclass

import pybullet as p

from realant_bringup import robot_spec
from realant_bringup.boards import BoardSpec


@dataclass(frozen=True)
class RealAntDimensions:
    torso_radius: float = 0.055
    torso_half_height: float = 0.03
    torso_mass: float = 1.0
    hip_mount_height: float = -0.03      # hip servos hang below the torso plate
    hip_length: float = 0.037
    hip_mass: float = 0.03
    ankle_length: float = 0.086
    ankle_mass: float = 0.08
    foot_radius: float = 0.01
    leg_thickness: float = 0.02
    board_margin: float = 0.008          # white border around the torso board's markers

    def standing_height(self, ankle_angle: float) -> float:
        """Torso-centre height when all four feet touch the floor at this ankle angle."""
        return self.ankle_length * math.sin(ankle_angle) + self.foot_radius - self.hip_mount_height


def _box_inertia_diagonal(mass, size):
    x, y, z = size
    return [mass / 12.0 * (y * y + z * z), mass / 12.0 * (x * x + z * z), mass / 12.0 * (x * x + y * y)]


def create_textured_quad(client: int, size_x: float, size_y: float, texture_id: int):
    """A flat, upward-facing rectangle whose texture spans it exactly (u along x, v along -y)."""
    hx, hy = size_x / 2.0, size_y / 2.0
    vertices = [[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]]
    # The renderer puts texture row 0 (the top of the sheet) at v = 1: +y of the board frame.
    uvs = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    indices = [0, 1, 2, 0, 2, 3]
    normals = [[0.0, 0.0, 1.0]] * 4
    shape = p.createVisualShape(p.GEOM_MESH, vertices=vertices, indices=indices, uvs=uvs,
                                normals=normals, physicsClientId=client)
    return shape


def build_realant(client: int, base_position, base_yaw: float, board: BoardSpec, board_texture: int,
                  dims: RealAntDimensions = RealAntDimensions()) -> int:
    """Create the robot; return its body id. Joint order = robot_spec.JOINT_NAMES."""
    grey = [0.35, 0.35, 0.38, 1.0]
    dark = [0.15, 0.15, 0.15, 1.0]

    torso_collision = p.createCollisionShape(p.GEOM_CYLINDER, radius=dims.torso_radius,
                                             height=2 * dims.torso_half_height, physicsClientId=client)
    torso_visual = p.createVisualShape(p.GEOM_BOX, halfExtents=[dims.torso_radius * 0.9, dims.torso_radius * 0.9,
                                                                 dims.torso_half_height],
                                       rgbaColor=grey, physicsClientId=client)
    board_size = (board.width + 2 * dims.board_margin, board.height + 2 * dims.board_margin)
    board_visual = create_textured_quad(client, *board_size, board_texture)

    link_masses, link_collisions, link_visuals = [], [], []
    link_positions, link_orientations = [], []
    inertial_positions, inertial_orientations = [], []
    parents, joint_types, joint_axes = [], [], []

    hip_size = (dims.hip_length, dims.leg_thickness, dims.leg_thickness)
    ankle_size = (dims.ankle_length, dims.leg_thickness * 0.8, dims.leg_thickness * 0.8)
    # Shape frames are relative to the link frame (at the joint): centre each box half-way along its link.
    hip_box = dict(halfExtents=[s / 2 for s in hip_size])
    hip_offset = [dims.hip_length / 2, 0.0, 0.0]
    ankle_box = dict(halfExtents=[s / 2 for s in ankle_size])
    ankle_offset = [dims.ankle_length / 2, 0.0, 0.0]

    for leg, azimuth in enumerate(robot_spec.LEG_AZIMUTH_RAD):
        leg_yaw = p.getQuaternionFromEuler([0.0, 0.0, azimuth])
        # Hip link: frame at the hip joint, x along the leg, centre of mass half-way along.
        hip_joint_in_torso = [dims.torso_radius * math.cos(azimuth), dims.torso_radius * math.sin(azimuth),
                              dims.hip_mount_height]
        link_masses.append(dims.hip_mass)
        link_collisions.append(p.createCollisionShape(p.GEOM_BOX, collisionFramePosition=hip_offset,
                                                      physicsClientId=client, **hip_box))
        link_visuals.append(p.createVisualShape(p.GEOM_BOX, visualFramePosition=hip_offset, rgbaColor=dark,
                                                physicsClientId=client, **hip_box))
        link_positions.append(hip_joint_in_torso)
        link_orientations.append(leg_yaw)
        inertial_positions.append([dims.hip_length / 2, 0.0, 0.0])
        inertial_orientations.append([0, 0, 0, 1])
        parents.append(0)
        joint_types.append(p.JOINT_REVOLUTE)
        joint_axes.append([0.0, 0.0, 1.0])

        # Lower leg: frame at the ankle joint (end of the hip link), x along the
        # leg when the ankle is at 0; rotating about +y pushes the foot down.
        # A foot sphere at the end is part of the same collision compound.
        ankle_collision = p.createCollisionShapeArray(
            [p.GEOM_BOX, p.GEOM_SPHERE],
            halfExtents=[[s / 2 for s in ankle_size], [0, 0, 0]],
            radii=[0.0, dims.foot_radius],
            collisionFramePositions=[ankle_offset, [dims.ankle_length, 0.0, 0.0]],
            physicsClientId=client)
        link_masses.append(dims.ankle_mass)
        link_collisions.append(ankle_collision)
        link_visuals.append(p.createVisualShape(p.GEOM_BOX, visualFramePosition=ankle_offset, rgbaColor=grey,
                                                physicsClientId=client, **ankle_box))
        # A child link's frame is placed relative to its parent's link frame.
        link_positions.append([dims.hip_length, 0.0, 0.0])
        link_orientations.append([0, 0, 0, 1])
        inertial_positions.append([dims.ankle_length / 2, 0.0, 0.0])
        inertial_orientations.append([0, 0, 0, 1])
        parents.append(len(link_masses) - 1)  # 1-based index of the hip link just added
        joint_types.append(p.JOINT_REVOLUTE)
        joint_axes.append([0.0, 1.0, 0.0])

    # The marker board: a massless-looking thin link fixed on top of the torso.
    link_masses.append(0.001)
    link_collisions.append(-1)
    link_visuals.append(board_visual)
    link_positions.append([0.0, 0.0, dims.torso_half_height + 0.0005])
    link_orientations.append([0, 0, 0, 1])
    inertial_positions.append([0, 0, 0])
    inertial_orientations.append([0, 0, 0, 1])
    parents.append(0)
    joint_types.append(p.JOINT_FIXED)
    joint_axes.append([0.0, 0.0, 1.0])

    body = p.createMultiBody(
        baseMass=dims.torso_mass, baseCollisionShapeIndex=torso_collision, baseVisualShapeIndex=torso_visual,
        basePosition=list(base_position), baseOrientation=p.getQuaternionFromEuler([0.0, 0.0, base_yaw]),
        linkMasses=link_masses, linkCollisionShapeIndices=link_collisions, linkVisualShapeIndices=link_visuals,
        linkPositions=link_positions, linkOrientations=link_orientations,
        linkInertialFramePositions=inertial_positions, linkInertialFrameOrientations=inertial_orientations,
        linkParentIndices=parents, linkJointTypes=joint_types, linkJointAxis=joint_axes,
        physicsClientId=client)
    p.changeVisualShape(body, len(link_masses) - 1, textureUniqueId=board_texture, rgbaColor=[1, 1, 1, 1],
                        physicsClientId=client)
    for joint in range(p.getNumJoints(body, physicsClientId=client) - 1):
        limits = (robot_spec.JOINT_LOWER[joint], robot_spec.JOINT_UPPER[joint])
        p.changeDynamics(body, joint, jointLowerLimit=limits[0], jointUpperLimit=limits[1],
                         physicsClientId=client)
    for foot_link in range(1, 2 * robot_spec.NUM_LEGS, 2):
        p.changeDynamics(body, foot_link, lateralFriction=0.9, physicsClientId=client)
    return body


BOARD_LINK_INDEX = 2 * robot_spec.NUM_LEGS   # the fixed link carrying the torso board
