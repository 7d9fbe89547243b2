"""PyTorch side of RobotMDM: PPO, the critic, MDM, the evaluator, fine-tuning and evaluation.

On CUDA, float32 matrix products and convolutions may use TF32 tensor cores (10-bit mantissa
inputs, float32 accumulation): the transformer and MLP training and sampling here are several
times faster that way on Hopper cards, and their tolerance to that rounding is far above it.
CPU arithmetic is unaffected.
"""

import torch

torch.backends.cuda.matmul.allow_tf32 = True
torch.backends.cudnn.allow_tf32 = True
