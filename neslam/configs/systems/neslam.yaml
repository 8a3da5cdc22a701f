# The paper's system: keypoint tracking (3x3 patches, ICP term, online refinement of the
# keypoint net) on the depth completion network's (D, S). Laid over the dataset kind's preset
# by `neslam run --system neslam`; --set items still come last.
tracking:
  selector: keypoints
prior:
  kind: learned
