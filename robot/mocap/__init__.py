"""Bring-your-own-mocap import: BVH, HumanML3D and DeepMimic readers, canonical keypoints, batched IK retargeting.

Pipeline: reader (BVH / HumanML3D / DeepMimic) -> canonical keypoints (z up, metres, 30 fps) -> scaling to the
robot's proportions -> batched damped-least-squares IK in torch -> (n, 47) motion features.
"""
