"""The landing-trajectory GAN (Xiang et al., AIAA SciTech 2023; Social-GAN style, one agent).

Both networks take RAW coordinates in the site frame (ENU, the landing pad at the origin): the
per-dataset scaling lives inside forward() as buffers, so an exported ONNX graph needs no pre- or
post-processing.

- Generator: per-step Linear embedding of the observed displacements -> LSTM encoder -> its final
  hidden state concatenated with noise (z ~ N(0,1) passed in, times `noise_scale`) -> MLP -> the
  initial hidden state of an LSTM decoder that rolls out 10 steps, each fed the embedding of its
  own last predicted displacement; Linear(H->3) gives displacements, summed from the last observed
  point. Output: 10 absolute points. With `injection="steps"` the noise is split into 10 chunks
  instead, chunk t fed beside decoder step t's input (the context MLP then sees only the
  encoder's state): fresh randomness at every step, as the simulated process draws every tick.
  With `noise_head` each chunk (and its uniform transform) also enters that step's output head.
  With `pull` each step's displacement also adds a learned per-step multiple of the position it
  starts from (the pad is the origin), the form of the simulated process's velocity.
- Discriminator: the same kind of encoder over the 19 steps of a 20-point trajectory, then an MLP
  to one logit ("real" high).
- mode "paper": every step's input is its displacement only (translation-invariant, as the
  authors'). mode "pad": each step also carries its position relative to the pad (the frame
  origin), so the model can know where it is going.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any, Literal, cast

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from touchdown_models.data import HORIZON

Mode = Literal["pad", "paper"]
MODES: tuple[Mode, ...] = ("pad", "paper")
# Where the generator's noise enters: "context" (the paper's: once, into the decoder's initial
# state) or "steps" (z split into HORIZON equal chunks, chunk t fed to decoder step t beside its
# input, as the simulated process draws fresh noise every tick).
Injection = Literal["context", "steps"]
INJECTIONS: tuple[Injection, ...] = ("context", "steps")
_SQRT1_2 = 0.7071067811865476


@dataclass(frozen=True)
class GanConfig:
    """Sizes of both networks. The defaults are the paper's (embedding 32, hidden 128, noise 8)."""

    embedding: int = 32
    hidden: int = 128
    noise_dim: int = 8
    # The authors multiply their noise by 10; with our normalised inputs 1 is the natural scale.
    noise_scale: float = 1.0
    # Hidden widths of the generator's context MLP ([H + D] -> gen_mlp... -> H).
    gen_mlp: tuple[int, ...] = (64,)
    # Hidden widths of the discriminator's classifier ([H] -> dis_mlp... -> 1).
    dis_mlp: tuple[int, ...] = (64,)
    mode: Mode = "pad"
    injection: Injection = "context"
    # Feed each decoder step its own index ((t + 1) / HORIZON): how far ahead it predicts, which
    # the process's velocity (goal - pos) / (ticks left) depends on.
    step_feature: bool = False
    # Each decoder step predicts the change of the displacement (so an untrained decoder is
    # constant velocity) instead of the displacement itself.
    residual: bool = False
    # Each step's noise chunk, and its uniform transform erf(z / sqrt 2) (U(-1, 1) per
    # coordinate), also reach the output head directly: the simulated process adds uniform noise
    # to each tick's velocity, a box a Gaussian's smooth map cannot match at the last step.
    noise_head: bool = False
    # Predicted positions are held at or above the ground (z >= 0 in the site frame), as the
    # simulated process holds them: a landed drone's height is exactly 0, a point mass no smooth
    # map of Gaussian noise makes.
    ground: bool = False
    # Per decoder step, a gain on that step's noise chunk (empty: all 1), fitted after training by
    # `touchdown_models.calibrate` so each step's spread covers the truth as often as it should.
    noise_gain: tuple[float, ...] = ()
    # With noise_head: that direct noise is scaled per axis by a gate in (0, 1) read from the
    # decoder's state, so it can vanish where the process clips (a descent at its limit has no
    # vertical noise).
    noise_gate: bool = False
    # Each decoder step's displacement also gets a learned per-step, per-axis multiple of the
    # position it starts from (the pad at the origin; zero at the start of training). The
    # simulated process's velocity is (goal - pos) / (ticks left): a multiple -1/10 .. -1 of the
    # position, which an LSTM reproduces only approximately (at the last step the whole position
    # must cancel, and what it leaks biases the landing point).
    pull: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {self.mode!r}")
        if self.injection not in INJECTIONS:
            raise ValueError(f"injection must be one of {INJECTIONS}, not {self.injection!r}")
        if self.noise_gain and (self.injection != "steps" or len(self.noise_gain) != HORIZON):
            raise ValueError(f"noise_gain needs per-step noise and {HORIZON} gains")
        if self.pull and self.mode != "pad":
            raise ValueError('pull needs the pad-relative mode ("pad")')
        if self.noise_gate and not self.noise_head:
            raise ValueError("noise_gate needs noise_head")
        if self.noise_head and self.injection != "steps":
            raise ValueError('noise_head needs per-step noise (injection "steps")')
        if self.injection == "steps" and self.noise_dim % HORIZON != 0:
            raise ValueError(f"per-step noise needs noise_dim a multiple of {HORIZON}")
        if min(self.embedding, self.hidden, self.noise_dim, *self.gen_mlp, *self.dis_mlp) < 1:
            raise ValueError("every size must be >= 1")

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["gen_mlp"] = list(self.gen_mlp)
        d["dis_mlp"] = list(self.dis_mlp)
        d["noise_gain"] = list(self.noise_gain)
        return d

    @staticmethod
    def from_json(d: dict[str, Any]) -> GanConfig:
        return GanConfig(
            embedding=int(d["embedding"]),
            hidden=int(d["hidden"]),
            noise_dim=int(d["noise_dim"]),
            noise_scale=float(d["noise_scale"]),
            gen_mlp=tuple(int(v) for v in d["gen_mlp"]),
            dis_mlp=tuple(int(v) for v in d["dis_mlp"]),
            mode=cast(Mode, d["mode"]),
            # Checkpoints from before per-step noise existed are "context".
            injection=cast(Injection, d.get("injection", "context")),
            step_feature=bool(d.get("step_feature", False)),
            residual=bool(d.get("residual", False)),
            noise_head=bool(d.get("noise_head", False)),
            noise_gate=bool(d.get("noise_gate", False)),
            ground=bool(d.get("ground", False)),
            noise_gain=tuple(float(v) for v in d.get("noise_gain", ())),
            pull=bool(d.get("pull", False)),
        )


@dataclass(frozen=True)
class Normalization:
    """Per-axis scales the networks divide their inputs by (and multiply their outputs by).

    Scales only, no offsets: the pad mode relies on the pad staying at the origin. RMS rather than
    std, so a dataset that always moves one way (descent) keeps its magnitude.
    """

    disp_scale: tuple[float, float, float]
    pos_scale: tuple[float, float, float]

    @staticmethod
    def from_data(trajs: npt.NDArray[np.float64]) -> Normalization:
        """RMS per axis of the 19 steps and of the 20 positions of the training trajectories."""
        if trajs.ndim != 3 or trajs.shape[1:] != (2 * HORIZON, 3) or len(trajs) == 0:
            raise ValueError(f"need trajectories [N, 20, 3], got {trajs.shape}")
        d = np.sqrt(np.mean(np.diff(trajs, axis=1) ** 2, axis=(0, 1)))
        p = np.sqrt(np.mean(trajs**2, axis=(0, 1)))

        # A constant axis (e.g. a flat simulated z) would divide by zero: leave it unscaled.
        def fix(v: npt.NDArray[np.float64]) -> tuple[float, float, float]:
            a = [float(x) if x > 1e-9 else 1.0 for x in v]
            return (a[0], a[1], a[2])

        return Normalization(fix(d), fix(p))

    def to_json(self) -> dict[str, list[float]]:
        return {"disp_scale": list(self.disp_scale), "pos_scale": list(self.pos_scale)}

    @staticmethod
    def from_json(d: dict[str, Any]) -> Normalization:
        ds = [float(v) for v in d["disp_scale"]]
        ps = [float(v) for v in d["pos_scale"]]
        return Normalization((ds[0], ds[1], ds[2]), (ps[0], ps[1], ps[2]))

    def dumps(self) -> str:
        return json.dumps(self.to_json())


def mlp(dims: list[int]) -> nn.Sequential:
    """Linear layers with ReLU between them (none after the last: it feeds an LSTM state/logit)."""
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class _Scaled(nn.Module):
    """Holds the normalisation as buffers (saved in the state dict, constants in ONNX)."""

    disp_scale: Tensor
    pos_scale: Tensor

    def __init__(self, cfg: GanConfig, norm: Normalization) -> None:
        super().__init__()
        self.cfg = cfg
        self.norm = norm
        self.register_buffer("disp_scale", torch.tensor(norm.disp_scale, dtype=torch.float32))
        self.register_buffer("pos_scale", torch.tensor(norm.pos_scale, dtype=torch.float32))
        self.in_dim = 3 if cfg.mode == "paper" else 6

    def features(self, disp: Tensor, pos: Tensor) -> Tensor:
        """One step's input from its raw displacement and the raw point it reaches (..., 3)."""
        d = disp / self.disp_scale
        if self.cfg.mode == "paper":
            return d
        return torch.cat([d, pos / self.pos_scale], dim=-1)

    def steps(self, points: Tensor) -> Tensor:
        """[B, T, 3] points -> [B, T-1, in_dim] step inputs."""
        return self.features(points[:, 1:] - points[:, :-1], points[:, 1:])


class Generator(_Scaled):
    """obs [B, 10, 3] (raw), z [B, noise_dim] ~ N(0, 1) -> pred [B, 10, 3] (raw, absolute)."""

    def __init__(self, cfg: GanConfig, norm: Normalization) -> None:
        super().__init__(cfg, norm)
        e, h = cfg.embedding, cfg.hidden
        self.enc_embed = nn.Linear(self.in_dim, e)
        self.encoder = nn.LSTM(e, h, batch_first=True)
        self.per_step = cfg.noise_dim // HORIZON if cfg.injection == "steps" else 0
        ctx_noise = 0 if self.per_step else cfg.noise_dim
        self.context = mlp([h + ctx_noise, *cfg.gen_mlp, h])
        self.dec_embed = nn.Linear(self.in_dim, e)
        self.decoder = nn.LSTM(e + self.per_step + int(cfg.step_feature), h, batch_first=True)
        if cfg.noise_gate:
            # The LSTM's output predicts the step; the noise enters scaled by a per-axis gate.
            self.head = nn.Linear(h, 3)
            self.noise_map = nn.Linear(2 * self.per_step, 3, bias=False)
            self.gate = nn.Linear(h, 3)
        else:
            self.head = nn.Linear(h + (2 * self.per_step if cfg.noise_head else 0), 3)
        if cfg.pull:
            self.pull = nn.Parameter(torch.zeros(HORIZON, 3))

    def encode(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """What the decoder needs: (h [B, H] the encoder's final hidden state, last_point [B, 3]
        the last observed point, last_disp [B, 3] the last observed displacement), all raw units
        except h."""
        _, (h, _) = self.encoder(self.enc_embed(self.steps(obs)))
        hid: Tensor = h[0]
        return hid, obs[:, -1], obs[:, -1] - obs[:, -2]

    def rollout(
        self, h: Tensor, last_point: Tensor, last_disp: Tensor, z: Tensor
    ) -> tuple[Tensor, Tensor]:
        """(pred [B, 10, 3] raw absolute points, the same steps normalised [B, 10, 3])."""
        z = z * self.cfg.noise_scale
        if self.cfg.noise_gain:
            gain = torch.tensor(self.cfg.noise_gain, dtype=z.dtype)
            z = z * gain.repeat_interleave(self.per_step)
        ctx: Tensor = self.context(h if self.per_step else torch.cat([h, z], dim=1))
        state = (ctx.unsqueeze(0), torch.zeros_like(ctx).unsqueeze(0))
        disp, pos = last_disp, last_point
        points: list[Tensor] = []
        steps: list[Tensor] = []
        # Unrolled on purpose: each step's input is the previous output, and ONNX export of a
        # Python loop gives 10 LSTM nodes that share one set of weights.
        for t in range(HORIZON):
            x = self.dec_embed(self.features(disp, pos))
            zt = z[:, t * self.per_step : (t + 1) * self.per_step]
            if self.per_step:
                x = torch.cat([x, zt], dim=1)
            if self.cfg.step_feature:
                x = torch.cat([x, torch.full_like(x[:, :1], (t + 1) / HORIZON)], dim=1)
            x = x.unsqueeze(1)
            out, state = self.decoder(x, state)
            h_t = out[:, 0]
            if self.cfg.noise_head:  # noise_gate implies it
                noise = torch.cat([zt, torch.erf(zt * _SQRT1_2)], dim=1)
            if self.cfg.noise_gate:
                step: Tensor = self.head(h_t) + torch.sigmoid(self.gate(h_t)) * self.noise_map(
                    noise
                )
            elif self.cfg.noise_head:
                step = self.head(torch.cat([h_t, noise], dim=1))
            else:
                step = self.head(h_t)
            if self.cfg.residual:
                step = step + disp / self.disp_scale
            disp = step * self.disp_scale
            if self.cfg.pull:
                disp = disp + self.pull[t] * pos
            if self.cfg.ground:
                nxt = pos + disp
                disp = torch.cat([nxt[:, :2], torch.relu(nxt[:, 2:])], dim=1) - pos
            pos = pos + disp
            steps.append(step)
            points.append(pos)
        return torch.stack(points, dim=1), torch.stack(steps, dim=1)

    def decode(self, h: Tensor, last_point: Tensor, last_disp: Tensor, z: Tensor) -> Tensor:
        return self.rollout(h, last_point, last_disp, z)[0]

    def forward(self, obs: Tensor, z: Tensor) -> Tensor:
        return self.decode(*self.encode(obs), z)


class Discriminator(_Scaled):
    """traj [B, 20, 3] (raw) -> score [B], a logit: real trajectories score high."""

    def __init__(self, cfg: GanConfig, norm: Normalization) -> None:
        super().__init__(cfg, norm)
        self.embed = nn.Linear(self.in_dim, cfg.embedding)
        self.encoder = nn.LSTM(cfg.embedding, cfg.hidden, batch_first=True)
        self.classifier = mlp([cfg.hidden, *cfg.dis_mlp, 1])

    def forward(self, traj: Tensor) -> Tensor:
        _, (h, _) = self.encoder(self.embed(self.steps(traj)))
        score: Tensor = self.classifier(h[0])
        return score[:, 0]


class Encoder(nn.Module):
    """The generator's first half, for export: obs -> (h, last_point, last_disp)."""

    def __init__(self, g: Generator) -> None:
        super().__init__()
        self.g = g

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        return self.g.encode(obs)


class Decoder(nn.Module):
    """The generator's second half, for export: (h, last_point, last_disp, z) -> pred."""

    def __init__(self, g: Generator) -> None:
        super().__init__()
        self.g = g

    def forward(self, h: Tensor, last_point: Tensor, last_disp: Tensor, z: Tensor) -> Tensor:
        return self.g.decode(h, last_point, last_disp, z)


def n_params(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())
