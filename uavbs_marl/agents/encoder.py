"""A small convolutional encoder for map observations (`env.observation = "map"`), for the learners that read maps.

A map observation is flat: C x W x H cells of the grid (`envs.world.MAP_CHANNELS`), then a few scalars (the time
left, and a shared network's one-hot UAV id). `MapEncoder` reads the cells as an image: two 3 x 3 convolutions
(the second of stride 2, so a 20 x 20 grid becomes 10 x 10 features), ReLU, flattened, and the scalars appended
after them, unchanged, for the MLP that follows. Two layers see 7 x 7 cells around each feature: enough for an
obstacle's shadow and a user's neighbourhood; the MLP above relates them across the grid.

On the UAV-centred window ((2W - 1) x (2H - 1) cells, `centred`) the first layer has stride 2 too, so that it
costs what the grid costs with stride 1; the UAV's cell and its four neighbours still fall in the one
centre feature of the first layer.

G encoders run side by side (one per UAV, or G = 1 shared), on inputs [G, M, D] like `ppo.GroupMLP`'s. Weights
are drawn from the caller's generator (orthogonal, gain sqrt 2, biases 0), so a seed fixes them.
"""

from __future__ import annotations

import torch

CHANNELS = (8, 16)  # the two convolutions' output channels: measured, (16, 32) made an update 3 times slower


class MapEncoder(torch.nn.Module):
    """G conv encoders of [G, M, C W H + extra] inputs -> [G, M, n_features + extra]."""

    def __init__(self, n_groups: int, map_shape: tuple[int, int, int], generator, centred: bool = False):
        super().__init__()
        C, W, H = map_shape
        first_stride = 2 if centred else 1
        self.map_shape, self.map_size = (C, W, H), C * W * H
        self.encoders = torch.nn.ModuleList()
        for _ in range(n_groups):
            layers = [torch.nn.Conv2d(C, CHANNELS[0], 3, stride=first_stride, padding=1), torch.nn.ReLU(),
                      torch.nn.Conv2d(CHANNELS[0], CHANNELS[1], 3, stride=2, padding=1), torch.nn.ReLU(),
                      torch.nn.Flatten()]
            for layer in layers:
                if isinstance(layer, torch.nn.Conv2d):
                    with torch.no_grad():
                        torch.nn.init.orthogonal_(layer.weight.view(layer.out_channels, -1), gain=2 ** 0.5,
                                                  generator=generator)
                        layer.bias.zero_()
            self.encoders.append(torch.nn.Sequential(*layers))
        w, h = -(-W // first_stride), -(-H // first_stride)
        self.n_features = CHANNELS[1] * (-(-w // 2)) * (-(-h // 2))

    def out_size(self, n_in: int) -> int:
        """The width of the output for inputs of width n_in (the map's cells and n_in - C W H scalars)."""
        return self.n_features + n_in - self.map_size

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        G, M = x.shape[:2]
        maps = x[..., : self.map_size].reshape(G, M, *self.map_shape)
        # channels-last: torch's CPU convolutions ran twice as fast so (measured on a 15 x 15 map, batch 3,200)
        feats = torch.stack([enc(maps[g].contiguous(memory_format=torch.channels_last))
                             for g, enc in enumerate(self.encoders)])
        return torch.cat([feats, x[..., self.map_size:]], dim=-1)


def map_network(encoder: MapEncoder | None, head: torch.nn.Module) -> torch.nn.Module:
    """The encoder then the head (an MLP on its output), or the head alone for the paper's observation."""
    return head if encoder is None else torch.nn.Sequential(encoder, head)
