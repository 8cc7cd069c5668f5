# GPU override for the perception host: slam (PIN-style backend, PyTorch) and the segmenter on
# an NVIDIA GPU. CPU hosts leave this file out, so compose.yaml alone never asks for a GPU.
#   make gpu-images
#   docker compose -f compose.yaml -f compose.gpu.yaml --profile perception up
# Needs the NVIDIA container toolkit on the host (the `nvidia` device driver of Docker).
# GPU_BASE_IMAGE: the base of the GPU runtime (default stembot-base:bookworm: PyTorch's CUDA
# wheels carry their own CUDA libraries and the toolkit mounts the driver).
x-gpu: &gpu
  resources:
    reservations:
      devices:
        - driver: nvidia
          count: ${GPU_COUNT:-1}
          capabilities: [gpu]

services:
  runtime-gpu:
    profiles: [build]
    image: stembot-runtime:gpu
    build:
      context: .
      dockerfile: deploy/docker/Dockerfile.runtime
      args:
        BASE_IMAGE: ${GPU_BASE_IMAGE:-stembot-base:bookworm}
        VARIANT: gpu

  slam:
    image: stembot-slam:gpu
    build:
      args:
        BASE_IMAGE: stembot-runtime:gpu
    environment:
      STEMBOT_SLAM_BACKEND: ${SLAM_BACKEND:-pin}
      NVIDIA_VISIBLE_DEVICES: all
    deploy: *gpu

  segmenter:
    image: ${SEGMENTER_IMAGE:-stembot-segmenter:gpu}
    build:
      args:
        BASE_IMAGE: stembot-runtime:gpu
    environment:
      # samclip needs its weights in the image or a volume (docs/deployment.md)
      STEMBOT_SEGMENTER_SEGMENTER__BACKEND: ${SEGMENTER_BACKEND:-geometric}
      NVIDIA_VISIBLE_DEVICES: all
    deploy: *gpu
