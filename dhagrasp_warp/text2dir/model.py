"""Text2Dir (DHAGrasp Sec. V-B1): a DDPM over the affordance directions D (2 hands x 6 parts x 3)
and masks M (2 x 6), conditioned on the object (point tokens, log scale) and the formatted text.

The 12 (hand, part) slots carry [D, M] (4 numbers each). A denoiser block cross-attends the slots
to the object tokens, then to the text tokens, then runs an MLP on each slot with the condition
vector (object, text, timestep). Classifier-free guidance: during training the whole condition is
replaced by learned null embeddings with probability ``p_uncond`` (10 %); sampling mixes
eps = eps_u + w (eps_c - eps_u). Loss L1 (the paper's two-branch DDPM loss):
|eps_dir - eps_theta_dir|^2 + lambda_mask |eps_mask - eps_theta_mask|^2, each a mean over its entries.
Hand order [right, left]; parts in :class:`dhagrasp_warp.hand.HandPart` order.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..store.atomic import atomic_write
from .encoders import DEFAULT_TEXT_ENCODER, make_text_encoder
from .parser import Instruction, TemplateParser, Vocabulary
from .points import PatchPointNet

FORMAT = "dhagrasp-warp-text2dir"
VERSION = 1
HANDS, PARTS = 2, 6
MAX_RADIUS = 1.5  # centred normalised objects have radius ~1/1.03


def normalisation(physical_vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and size s of a physical object (vertices in metres, (V, 3)) such that (x - centre) / s has
    radius 1/1.03 about the bounding-box centre: the frame of the training data (DexGraspNet-normalised
    meshes, whose physical size is s = their scale)."""
    v = np.asarray(physical_vertices, dtype=np.float64)
    centre = 0.5 * (v.max(0) + v.min(0))
    return centre, 1.03 * float(np.linalg.norm(v - centre, axis=1).max())


def consensus(D: torch.Tensor, on: torch.Tensor) -> torch.Tensor:
    """(K,) mean agreement of each of K samples (D (K, 2, 6, 3) unit rows, ``on`` (K, 2, 6) bool)
    with the other K - 1: a (hand, part) slot agrees 1 when both are off, (1 + cos) / 2 when both
    are on, 0 otherwise, averaged over the 12 slots. The most central samples score highest."""
    K = len(D)
    if K < 2:
        return torch.ones(K, device=D.device)
    d, m = D.reshape(K, -1, 3).float(), on.reshape(K, -1)
    cos = torch.einsum("iks,jks->ijk", d, d)
    both_on, both_off = m[:, None] & m[None], ~m[:, None] & ~m[None]
    agree = torch.where(both_on, 0.5 * (1 + cos), both_off.float()).mean(-1)
    return (agree.sum(1) - agree.diagonal()) / (K - 1)


@dataclass(frozen=True)
class Text2DirConfig:
    """Model and diffusion settings (stored in every checkpoint)."""

    text_encoder: str = DEFAULT_TEXT_ENCODER  # spec for make_text_encoder (hands:minilm)
    width: int = 128
    heads: int = 4
    layers: int = 2
    text_tokens: int = 4  # the text embedding is projected to this many key/value tokens
    point_groups: int = 16
    point_k: int = 32
    n_points: int = 512  # object points fed to the point encoder
    freeze_points: bool = False  # True for a pretrained point encoder (the paper's frozen PointBERT)
    steps: int = 100  # diffusion steps T (cosine schedule)
    lambda_mask: float = 1.0
    p_uncond: float = 0.1
    guidance: float = 5.0  # default classifier-free guidance weight w at sampling (chosen on held-out objects,
    # docs/results.md "Test-time adaptation, longer"; checkpoints trained before 2026-12-22 keep their 2.0)
    # each hand's own view of the text (a hands: encoder's half) projected and added to that hand's 6 slots, besides
    # the shared text tokens: with the shared tokens alone the swapped cross-part instructions came out the same, and
    # on a validation split dir_d rose from 65.9 to 89.1 % with it (docs/results.md, 2026-12-25). None (default): on
    # with a hands: encoder, off otherwise; off in checkpoints trained before (from_json)
    hand_text: bool | None = None

    def __post_init__(self):
        if self.width % self.heads:
            raise ValueError(f"Text2DirConfig.width ({self.width}) must be a multiple of heads ({self.heads})")
        if self.steps < 2 or not 0.0 <= self.p_uncond < 1.0 or self.lambda_mask < 0:
            raise ValueError(f"Text2DirConfig: need steps >= 2, 0 <= p_uncond < 1, lambda_mask >= 0 "
                             f"(got {self.steps}, {self.p_uncond}, {self.lambda_mask})")
        if self.n_points < self.point_k:
            raise ValueError(f"Text2DirConfig.n_points ({self.n_points}) must be >= point_k ({self.point_k})")
        hands = self.text_encoder.startswith("hands:")
        if self.hand_text and not hands:
            raise ValueError(f"Text2DirConfig.hand_text needs a hands: text encoder, got {self.text_encoder!r}")
        if self.hand_text is None:
            object.__setattr__(self, "hand_text", hands)   # frozen: the default resolved once, as stored

    @classmethod
    def from_json(cls, d: dict) -> Text2DirConfig:
        """A stored config; one without ``text_encoder`` predates the MiniLM default: hash; one without
        ``hand_text`` predates it: off."""
        return cls(**{"text_encoder": "hash", "hand_text": False,
                      **{f.name: d[f.name] for f in fields(cls) if f.name in d}})


def cosine_alpha_bar(steps: int) -> torch.Tensor:
    """(T,) cumulative alphas of the cosine schedule (Nichol & Dhariwal), betas clipped at 0.999."""
    s = torch.linspace(0, 1, steps + 1, dtype=torch.float64)
    f = torch.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
    return torch.cumprod(1 - betas, 0)


def reverse_step(x: torch.Tensor, eps: torch.Tensor, i: int, alpha_bar: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """One DDPM ancestral step x_i -> x_{i-1} (Ho et al. 2020, Eq. 6-7) given the predicted noise,
    with the x_0 estimate clipped to [-1, 1]; no noise is added at i = 0."""
    a_prev = alpha_bar[i - 1] if i > 0 else torch.ones((), dtype=alpha_bar.dtype, device=alpha_bar.device)
    beta = 1 - alpha_bar[i] / a_prev
    x0 = ((x - (1 - alpha_bar[i]).sqrt() * eps) / alpha_bar[i].sqrt()).clamp(-1, 1)
    mean = (a_prev.sqrt() * beta * x0 + (1 - beta).sqrt() * (1 - a_prev) * x) / (1 - alpha_bar[i])
    return mean + ((1 - a_prev) / (1 - alpha_bar[i]) * beta).sqrt() * noise if i > 0 else mean


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freq = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / half)
    arg = t.float()[:, None] * freq[None]
    return torch.cat((arg.sin(), arg.cos()), dim=-1)


class Block(nn.Module):
    """Cross-attention to object tokens, then to text tokens, then a conditioned MLP per slot."""

    def __init__(self, w: int, heads: int):
        super().__init__()
        self.n1, self.n2, self.n3 = nn.LayerNorm(w), nn.LayerNorm(w), nn.LayerNorm(w)
        self.obj = nn.MultiheadAttention(w, heads, batch_first=True)
        self.txt = nn.MultiheadAttention(w, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(2 * w, 2 * w), nn.GELU(), nn.Linear(2 * w, w))

    def forward(self, h, obj, txt, cond):
        q = self.n1(h)
        h = h + self.obj(q, obj, obj, need_weights=False)[0]
        q = self.n2(h)
        h = h + self.txt(q, txt, txt, need_weights=False)[0]
        return h + self.mlp(torch.cat((self.n3(h), cond[:, None].expand_as(h)), dim=-1))


class Text2Dir(nn.Module):
    """The Text2Dir diffusion model with its point encoder, frozen text encoder and text parser."""

    def __init__(self, cfg: Text2DirConfig = Text2DirConfig(), vocabulary: Vocabulary | None = None,
                 point_encoder: nn.Module | None = None):
        super().__init__()
        w = cfg.width
        self.cfg = cfg
        self.vocabulary = vocabulary or Vocabulary.demo()
        self.parser = TemplateParser(self.vocabulary)  # replaceable: any text -> Affordance callable
        self.text_encoder = make_text_encoder(cfg.text_encoder)
        self._text_cache: dict[str, torch.Tensor] = {}
        self.points = point_encoder or PatchPointNet(w, cfg.point_groups, cfg.point_k)
        self.points.requires_grad_(not cfg.freeze_points)
        self.obj_proj = nn.Linear(self.points.dim, w)
        self.scale_proj = nn.Sequential(nn.Linear(1, w), nn.GELU(), nn.Linear(w, w))
        self.text_proj = nn.Linear(self.text_encoder.dim, cfg.text_tokens * w)
        self.time_mlp = nn.Sequential(nn.Linear(w, w), nn.GELU(), nn.Linear(w, w))
        self.cond = nn.Sequential(nn.Linear(4 * w, w), nn.GELU(), nn.Linear(w, w))
        self.null_obj = nn.Parameter(torch.zeros(cfg.point_groups + 1, w))
        self.null_text = nn.Parameter(torch.zeros(cfg.text_tokens, w))
        if cfg.hand_text:   # each hand's half of the hands: embedding -> a vector added to that hand's slots
            self.hand_text_proj = nn.Linear(self.text_encoder.dim // HANDS, w)
            self.null_hand = nn.Parameter(torch.zeros(HANDS, w))
        self.slot = nn.Parameter(0.02 * torch.randn(HANDS * PARTS, w))
        self.inp = nn.Linear(4, w)
        self.blocks = nn.ModuleList(Block(w, cfg.heads) for _ in range(cfg.layers))
        self.out = nn.Sequential(nn.LayerNorm(w), nn.Linear(w, 4))
        self.register_buffer("alpha_bar", cosine_alpha_bar(cfg.steps).float(), persistent=False)

    # ------------------------------------------------------------------ conditions
    def instruction(self, text: str) -> Instruction:
        """What ``text`` conditions the model on. A sentence encoder (``free_text``) takes any
        wording: the template where the parser fits it, else the text as written with the hand
        fields the parser finds (:meth:`TemplateParser.fill`); the hash encoder, or a parser
        without ``fill``, needs the template (ParseError otherwise)."""
        if getattr(self.text_encoder, "free_text", False) and hasattr(self.parser, "fill"):
            return self.parser.fill(text)
        return Instruction.of(self.parser(text))

    def encode_text(self, texts: list[str]) -> torch.Tensor:
        """(B, dim) frozen embeddings of formatted texts (cached per distinct text)."""
        new = sorted({t for t in texts if t not in self._text_cache})
        if new:
            self._text_cache.update(zip(new, self.text_encoder(new)))
        return torch.stack([self._text_cache[t] for t in texts]).to(self.slot.device)

    def condition(self, points, log_scale, text_emb, drop=None):
        """Object tokens (B, G+1, W), text tokens (B, L, W), the object/text vector (B, 2W) and, with
        ``hand_text``, each hand's text vector (B, 2, W) (else None); rows where ``drop`` is True get the
        learned null condition."""
        tokens, glob = self.points(points - points.mean(dim=1, keepdim=True))
        scale = self.scale_proj(log_scale[:, None].float())
        obj = torch.cat((self.obj_proj(tokens), scale[:, None]), dim=1)
        txt = self.text_proj(text_emb).view(len(text_emb), self.cfg.text_tokens, -1)
        hand = self.hand_text_proj(text_emb.view(len(text_emb), HANDS, -1)) if self.cfg.hand_text else None
        if drop is not None:
            obj = torch.where(drop[:, None, None], self.null_obj.expand_as(obj), obj)
            txt = torch.where(drop[:, None, None], self.null_text.expand_as(txt), txt)
            if hand is not None:
                hand = torch.where(drop[:, None, None], self.null_hand.expand_as(hand), hand)
        return obj, txt, torch.cat((obj.mean(dim=1), txt.mean(dim=1)), dim=-1), hand

    def eps(self, x, t, obj, txt, vec, hand=None):
        """Predicted noise (B, 12, 4) of noisy slots x (B, 12, 4) at integer steps t (B,); ``hand`` (B, 2, W):
        each hand's text vector, added to its 6 slots (``hand_text``)."""
        temb = self.time_mlp(timestep_embedding(t, self.cfg.width))
        cond = self.cond(torch.cat((vec, temb, obj[:, -1]), dim=-1))
        h = self.inp(x) + self.slot + cond[:, None]
        if hand is not None:
            h = h + hand.repeat_interleave(PARTS, dim=1)
        for block in self.blocks:
            h = block(h, obj, txt, cond)
        return self.out(h)

    # ------------------------------------------------------------------ training
    def loss(self, points, log_scale, texts, D, M, generator=None) -> dict[str, torch.Tensor]:
        """L1 on a batch: points (B, N, 3) normalised, log_scale (B,), formatted texts, D (B, 2, 6, 3),
        M (B, 2, 6) in {0, 1}. Returns the total and its two branches. In training mode the condition
        is dropped for a random ``p_uncond`` share of the batch (classifier-free guidance)."""
        B, dev = len(D), D.device
        x0 = torch.cat((D, M[..., None].to(D.dtype)), dim=-1).reshape(B, HANDS * PARTS, 4)
        t = torch.randint(0, self.cfg.steps, (B,), device=dev, generator=generator)
        noise = torch.randn(x0.shape, device=dev, generator=generator)
        ab = self.alpha_bar[t][:, None, None]
        xt = ab.sqrt() * x0 + (1 - ab).sqrt() * noise
        drop = (torch.rand(B, device=dev, generator=generator) < self.cfg.p_uncond) & self.training
        pred = self.eps(xt, t, *self.condition(points, log_scale, self.encode_text(texts), drop))
        l_dir = (pred[..., :3] - noise[..., :3]).square().mean()
        l_mask = (pred[..., 3] - noise[..., 3]).square().mean()
        return {"loss": l_dir + self.cfg.lambda_mask * l_mask, "dir": l_dir, "mask": l_mask}

    # ------------------------------------------------------------------ sampling
    def check_points(self, points, what: str = "points") -> torch.Tensor:
        p = torch.as_tensor(np.asarray(points) if not torch.is_tensor(points) else points, dtype=torch.float32)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < self.cfg.point_k:
            raise ValueError(f"{what}: expected (N >= {self.cfg.point_k}, 3) object points, got {tuple(p.shape)}")
        if not bool(torch.isfinite(p).all()):
            raise ValueError(f"{what}: contains NaN or inf")
        radius = float((p - p.mean(0)).norm(dim=1).max())
        if radius > MAX_RADIUS or radius == 0.0:
            raise ValueError(f"{what}: max radius {radius:.3g} about the centre; pass the unit-normalised "
                             f"object (radius ~1/1.03) and its size as log_scale")
        return p

    @torch.no_grad()
    def sample(self, points, log_scale: float, text: str, n: int = 1, guidance: float | None = None,
               seed: int = 0, candidates: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample n (D (n, 2, 6, 3), M (n, 2, 6)) for normalised object points (N, 3) of physical
        size exp(log_scale) and text of any wording (through :meth:`instruction`). Rows of D are
        unit where M >= 0.5 and zero elsewhere; M is clamped to [0, 1]. With ``candidates`` k > 1,
        k n draws are made and the n that agree most with the others are kept (:func:`consensus`)."""
        if n < 1 or candidates < 1 or not math.isfinite(float(log_scale)):
            raise ValueError(f"Text2Dir.sample: need n >= 1, candidates >= 1 and a finite log_scale, "
                             f"got {n}, {candidates}, {log_scale}")
        if candidates > 1:
            D, M = self.sample(points, log_scale, text, n * candidates, guidance, seed)
            keep = torch.sort(consensus(D, M >= 0.5).argsort(descending=True, stable=True)[:n]).values
            return D[keep], M[keep]
        template = self.instruction(text).text
        dev = self.slot.device
        g = torch.Generator(device=dev).manual_seed(seed)
        p = self.check_points(points).to(dev)
        if len(p) > self.cfg.n_points:
            p = p[torch.randperm(len(p), device=dev, generator=g)[: self.cfg.n_points]]
        w = self.cfg.guidance if guidance is None else float(guidance)
        was_training = self.training
        self.eval()
        cond = self.condition(p[None].expand(2, -1, -1), torch.full((2,), float(log_scale), device=dev),
                              self.encode_text([template, template]), torch.tensor([False, True], device=dev))
        obj, txt, vec, hand = (None if c is None else c.repeat_interleave(n, dim=0) for c in cond)
        ab = self.alpha_bar
        x = torch.randn(n, HANDS * PARTS, 4, device=dev, generator=g)
        for i in reversed(range(self.cfg.steps)):
            t = torch.full((2 * n,), i, device=dev, dtype=torch.long)
            e_c, e_u = self.eps(x.repeat(2, 1, 1), t, obj, txt, vec, hand).chunk(2)
            x = reverse_step(x, e_u + w * (e_c - e_u), i, ab, torch.randn(x.shape, device=dev, generator=g))
        self.train(was_training)
        x = x.reshape(n, HANDS, PARTS, 4)
        norm = x[..., :3].norm(dim=-1)
        M = x[..., 3].clamp(0, 1)
        on = (M >= 0.5) & (norm > 1e-8)
        M = torch.where(on | (M < 0.5), M, torch.zeros_like(M))
        D = torch.where(on[..., None], x[..., :3] / norm.clamp_min(1e-8)[..., None], torch.zeros_like(x[..., :3]))
        return D, M

    def sample_object(self, obj, text: str, n: int = 1, guidance: float | None = None, seed: int = 0,
                      scale: float | None = None, candidates: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`sample` for an :class:`~dhagrasp_warp.objects.ObjectMesh` of any frame and units: its
        surface at physical size (``scale``, default ``obj.scale``) put in the frame Text2Dir was trained in
        (:func:`normalisation`). D is in the object's own axes (normalising moves and scales, never turns).
        ``candidates``: as in :meth:`sample`."""
        s = obj.scale if scale is None else float(scale)
        centre, size = normalisation(obj.vertices * s)
        points = obj.sample_surface(4 * self.cfg.n_points, seed=seed)[0]
        return self.sample((points * s - centre) / size, float(np.log(size)), text, n, guidance, seed, candidates)

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | Path, extra: dict | None = None) -> Path:
        """Write the weights, config and vocabulary to ``path`` (a .pt file), atomically."""
        path = Path(path)
        state = {"format": FORMAT, "version": VERSION, "config": asdict(self.cfg),
                 "vocabulary": {c: list(p) for c, p in self.vocabulary.parts.items()},
                 "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items()},
                 "extra": extra or {}}
        atomic_write(path, lambda f: torch.save(state, f))
        return path

    @classmethod
    def load(cls, path: str | Path, device="cpu") -> Text2Dir:
        """A model from a checkpoint file, or a folder holding ``text2dir.pt``."""
        path = Path(path)
        if path.is_dir():
            path = path / "text2dir.pt"
        if not path.is_file():
            raise ValueError(f"{path}: no Text2Dir checkpoint")
        try:
            ck = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises several types for damaged files
            raise ValueError(f"{path}: unreadable checkpoint ({type(e).__name__}: {e})") from e
        if not isinstance(ck, dict) or ck.get("format") != FORMAT or ck.get("version") != VERSION:
            raise ValueError(f"{path}: not a {FORMAT} v{VERSION} checkpoint")
        model = cls(Text2DirConfig.from_json(ck["config"]), Vocabulary({c: tuple(p) for c, p in ck["vocabulary"].items()}))
        model.load_state_dict(ck["state_dict"])
        return model.to(device).eval()
