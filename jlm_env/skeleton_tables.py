"""SMPL rest-pose numbers held by the project (metres, SMPL Y-up rest frame: x left, y up, z forward).

Offsets are each joint's rest position relative to its parent; row 0 is the pelvis rest position.
Numbers from the mean-shape MuJoCo SMPL humanoids of ZhengyiLuo/SMPLSim (neutral, BSD-3-Clause,
(c) 2024 Zhengyi Luo) and ZhengyiLuo/PHC (male/female, BSD-3-Clause-Clear, (c) 2023 Carnegie Mellon
University). The male/female pelvis rows of the converted source were axis-permuted (y, z, x); they are
stored here in the proper (x, y, z) order. Collision shapes are the neutral body's (the male/female box
sizes of the source were not converted to Y-up and are not used).
"""

from __future__ import annotations

NEUTRAL_OFFSETS: list[list[float]] = [
    [-0.0018, -0.2233, 0.0282],  # 0 Pelvis
    [0.0695, -0.0914, -0.0068],  # 1 L_Hip
    [-0.0677, -0.0905, -0.0043],  # 2 R_Hip
    [-0.0025, 0.109, -0.0267],  # 3 Spine1
    [0.0343, -0.3752, -0.0045],  # 4 L_Knee
    [-0.0383, -0.3826, -0.0089],  # 5 R_Knee
    [0.0055, 0.1352, 0.0011],  # 6 Spine2
    [-0.0136, -0.398, -0.0437],  # 7 L_Ankle
    [0.0158, -0.3984, -0.0423],  # 8 R_Ankle
    [0.0015, 0.0529, 0.0254],  # 9 Spine3
    [0.0264, -0.0558, 0.1193],  # 10 L_Foot
    [-0.0254, -0.0481, 0.1233],  # 11 R_Foot
    [-0.0028, 0.2139, -0.0429],  # 12 Neck
    [0.0788, 0.1217, -0.0341],  # 13 L_Collar
    [-0.0818, 0.1188, -0.0386],  # 14 R_Collar
    [0.0052, 0.065, 0.0513],  # 15 Head
    [0.091, 0.0305, -0.0089],  # 16 L_Shoulder
    [-0.096, 0.0326, -0.0091],  # 17 R_Shoulder
    [0.2596, -0.0128, -0.0275],  # 18 L_Elbow
    [-0.2537, -0.0133, -0.0214],  # 19 R_Elbow
    [0.2492, 0.009, -0.0012],  # 20 L_Wrist
    [-0.2553, 0.0078, -0.0056],  # 21 R_Wrist
    [0.084, -0.0082, -0.0149],  # 22 L_Hand
    [-0.0846, -0.0061, -0.0103],  # 23 R_Hand
]

MALE_OFFSETS: list[list[float]] = [
    [-0.0022, -0.2408, 0.0286],  # 0 Pelvis
    [0.0586, -0.0823, -0.0177],  # 1 L_Hip
    [-0.0603, -0.0905, -0.0135],  # 2 R_Hip
    [0.0044, 0.1244, -0.0384],  # 3 Spine1
    [0.0435, -0.3865, 0.008],  # 4 L_Knee
    [-0.0433, -0.3837, -0.0048],  # 5 R_Knee
    [0.0045, 0.138, 0.0268],  # 6 Spine2
    [-0.0148, -0.4269, -0.0374],  # 7 L_Ankle
    [0.0191, -0.42, -0.0346],  # 8 R_Ankle
    [-0.0023, 0.056, 0.0029],  # 9 Spine3
    [0.0411, -0.0603, 0.122],  # 10 L_Foot
    [-0.0348, -0.0621, 0.1303],  # 11 R_Foot
    [-0.0134, 0.2116, -0.0335],  # 12 Neck
    [0.0717, 0.114, -0.0189],  # 13 L_Collar
    [-0.083, 0.1125, -0.0237],  # 14 R_Collar
    [0.0101, 0.0889, 0.0504],  # 15 Head
    [0.1229, 0.0452, -0.019],  # 16 L_Shoulder
    [-0.1132, 0.0469, -0.0085],  # 17 R_Shoulder
    [0.2553, -0.0156, -0.0229],  # 18 L_Elbow
    [-0.2601, -0.0144, -0.0313],  # 19 R_Elbow
    [0.2657, 0.0127, -0.0074],  # 20 L_Wrist
    [-0.2691, 0.0068, -0.006],  # 21 R_Wrist
    [0.0867, -0.0106, -0.0156],  # 22 L_Hand
    [-0.0888, -0.0087, -0.0101],  # 23 R_Hand
]

FEMALE_OFFSETS: list[list[float]] = [
    [-0.0009, -0.2114, 0.0278],  # 0 Pelvis
    [0.0714, -0.0896, -0.008],  # 1 L_Hip
    [-0.069, -0.089, -0.0048],  # 2 R_Hip
    [-0.0025, 0.1033, -0.0222],  # 3 Spine1
    [0.0307, -0.3642, -0.0067],  # 4 L_Knee
    [-0.0362, -0.3707, -0.0092],  # 5 R_Knee
    [0.0036, 0.1277, -0.0017],  # 6 Spine2
    [-0.0116, -0.3833, -0.0435],  # 7 L_Ankle
    [0.014, -0.3836, -0.0419],  # 8 R_Ankle
    [0.002, 0.0491, 0.0279],  # 9 Spine3
    [0.0233, -0.0546, 0.1144],  # 10 L_Foot
    [-0.022, -0.0464, 0.1179],  # 11 R_Foot
    [-0.002, 0.2082, -0.0498],  # 12 Neck
    [0.0753, 0.1178, -0.0369],  # 13 L_Collar
    [-0.077, 0.1156, -0.0418],  # 14 R_Collar
    [0.0035, 0.0623, 0.0502],  # 15 Head
    [0.0853, 0.0317, -0.0073],  # 16 L_Shoulder
    [-0.0892, 0.0328, -0.0098],  # 17 R_Shoulder
    [0.2512, -0.012, -0.0275],  # 18 L_Elbow
    [-0.246, -0.0132, -0.0202],  # 19 R_Elbow
    [0.238, 0.009, 0.0],  # 20 L_Wrist
    [-0.2452, 0.0086, -0.0035],  # 21 R_Wrist
    [0.0797, -0.0097, -0.0132],  # 22 L_Hand
    [-0.0804, -0.0072, -0.0104],  # 23 R_Hand
]

# Collision shapes per joint body (neutral body): type, size, pos or fromto, density (kg/m^3).
NEUTRAL_GEOMS: list[list[dict]] = [
    [
        {"type": "box", "size": [0.1069, 0.0722, 0.083], "pos": [-0.0, -0.0121, -0.0055], "density": 3165.83}
    ],  # 0 Pelvis
    [
        {
            "type": "capsule",
            "size": [0.0615],
            "fromto": [0.0069, -0.075, -0.0009, 0.0274, -0.3002, -0.0036],
            "density": 2040.816,
        }
    ],  # 1 L_Hip
    [
        {
            "type": "capsule",
            "size": [0.0606],
            "fromto": [-0.0077, -0.0765, -0.0018, -0.0306, -0.3061, -0.0071],
            "density": 2040.816,
        }
    ],  # 2 R_Hip
    [
        {
            "type": "capsule",
            "size": [0.0769],
            "fromto": [0.0025, 0.0608, 0.0005, 0.003, 0.0743, 0.0006],
            "density": 2040.816,
        }
    ],  # 3 Spine1
    [
        {
            "type": "capsule",
            "size": [0.0541],
            "fromto": [-0.0027, -0.0796, -0.0087, -0.0109, -0.3184, -0.035],
            "density": 1234.568,
        }
    ],  # 4 L_Knee
    [
        {
            "type": "capsule",
            "size": [0.0541],
            "fromto": [0.0032, -0.0797, -0.0085, 0.0126, -0.3187, -0.0338],
            "density": 1234.568,
        }
    ],  # 5 R_Knee
    [
        {
            "type": "capsule",
            "size": [0.0755],
            "fromto": [0.0007, 0.0238, 0.0114, 0.0008, 0.0291, 0.014],
            "density": 2040.816,
        }
    ],  # 6 Spine2
    [
        {"type": "box", "size": [0.0483, 0.0464, 0.085], "pos": [0.0233, -0.0239, 0.0242], "density": 449.072}
    ],  # 7 L_Ankle
    [
        {
            "type": "box",
            "size": [0.0483, 0.0478, 0.0865],
            "pos": [-0.0212, -0.0174, 0.0256],
            "density": 434.701,
        }
    ],  # 8 R_Ankle
    [
        {
            "type": "capsule",
            "size": [0.1002],
            "fromto": [-0.0009, 0.0682, -0.0173, -0.001, 0.0833, -0.0212],
            "density": 2040.816,
        }
    ],  # 9 Spine3
    [
        {"type": "box", "size": [0.0478, 0.02, 0.0496], "pos": [-0.003, 0.0055, 0.0248], "density": 423.207}
    ],  # 10 L_Foot
    [
        {"type": "box", "size": [0.0479, 0.0216, 0.0493], "pos": [0.0042, 0.0045, 0.0227], "density": 407.384}
    ],  # 11 R_Foot
    [
        {
            "type": "capsule",
            "size": [0.0436],
            "fromto": [0.001, 0.013, 0.0103, 0.0041, 0.052, 0.0411],
            "density": 1000.0,
        }
    ],  # 12 Neck
    [
        {
            "type": "capsule",
            "size": [0.0521],
            "fromto": [0.0182, 0.0061, -0.0018, 0.0728, 0.0244, -0.0071],
            "density": 1000.0,
        }
    ],  # 13 L_Collar
    [
        {
            "type": "capsule",
            "size": [0.0511],
            "fromto": [-0.0192, 0.0065, -0.0018, -0.0768, 0.026, -0.0073],
            "density": 1000.0,
        }
    ],  # 14 R_Collar
    [
        {
            "type": "box",
            "size": [0.0606, 0.1154, 0.076],
            "pos": [-0.0042, 0.0876, -0.0116],
            "density": 1018.07,
        }
    ],  # 15 Head
    [
        {
            "type": "capsule",
            "size": [0.0517],
            "fromto": [0.0519, -0.0026, -0.0055, 0.2077, -0.0102, -0.022],
            "density": 1000.0,
        }
    ],  # 16 L_Shoulder
    [
        {
            "type": "capsule",
            "size": [0.0531],
            "fromto": [-0.0507, -0.0027, -0.0043, -0.203, -0.0107, -0.0171],
            "density": 1000.0,
        }
    ],  # 17 R_Shoulder
    [
        {
            "type": "capsule",
            "size": [0.0405],
            "fromto": [0.0498, 0.0018, -0.0002, 0.1994, 0.0072, -0.0009],
            "density": 1000.0,
        }
    ],  # 18 L_Elbow
    [
        {
            "type": "capsule",
            "size": [0.0408],
            "fromto": [-0.0511, 0.0016, -0.0011, -0.2042, 0.0062, -0.0044],
            "density": 1000.0,
        }
    ],  # 19 R_Elbow
    [
        {
            "type": "capsule",
            "size": [0.0318],
            "fromto": [0.0168, -0.0016, -0.003, 0.0672, -0.0065, -0.012],
            "density": 1000.0,
        }
    ],  # 20 L_Wrist
    [
        {
            "type": "capsule",
            "size": [0.0326],
            "fromto": [-0.0169, -0.0012, -0.0021, -0.0677, -0.0049, -0.0083],
            "density": 1000.0,
        }
    ],  # 21 R_Wrist
    [
        {"type": "box", "size": [0.0585, 0.0158, 0.0538], "pos": [0.0493, 0.001, -0.0058], "density": 400.553}
    ],  # 22 L_Hand
    [
        {
            "type": "box",
            "size": [0.0569, 0.0164, 0.0546],
            "pos": [-0.0462, -0.0009, -0.0079],
            "density": 403.68,
        }
    ],  # 23 R_Hand
]
