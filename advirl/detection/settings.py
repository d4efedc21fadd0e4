"""Settings of the β-VAE detector: a plain dataclass, importable without PyTorch.

It is also the ``detect.vae`` config schema. ``latent`` and ``epochs`` left at ``None``
take the thesis's values for the world (6.3): 64 and 1000 for Four Rooms, 128 and 100
otherwise.
"""

from dataclasses import dataclass, replace
from typing import Optional

#: Thesis 6.3: (latent size, epochs) of the β-VAE by world.
THESIS_VAE = {"fourrooms": (64, 1000)}
THESIS_VAE_OTHER = (128, 100)


@dataclass  # not frozen: OmegaConf makes frozen dataclasses read-only, and overrides must apply
class VAEConfig:
    hidden: int = 128
    latent: Optional[int] = None
    epochs: Optional[int] = None
    beta: float = 0.1
    lr: float = 1e-3
    batch_size: int = 256
    embed: int = 32
    seed: int = 0
    threads: int = 1

    def for_world(self, world: str) -> "VAEConfig":
        """This config with the thesis's per-world latent size and epochs where unset."""
        latent, epochs = THESIS_VAE.get(world, THESIS_VAE_OTHER)
        return replace(self, latent=self.latent or latent, epochs=self.epochs or epochs)
