"""Ray sampling, volume rendering and losses for the neural field."""

from neslam.render import losses
from neslam.render.image import render_image
from neslam.render.sampler import sample_along_rays
from neslam.render.volume import render_rays

__all__ = ["losses", "render_image", "render_rays", "sample_along_rays"]
