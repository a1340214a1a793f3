"""The EvUnroll network (CVPR 2022, Zhou et al.), after the paper's Sec. 3.3 and its public design.

Inputs for one RS frame and one target time t_s (all (B, C, H, W), events already in RS pixels):
* `rs`: the RS image in [0, 1] (1 or 3 channels);
* `stack`: 16-bin polarity stack over the RS window (per-frame, independent of t_s);
* `row_stack`: 16 bins aligned to each row's own exposure (per-frame; for the optional deblur);
* `split`: 8 bins over [0, t_s] and 8 over [t_s, T];
* `tmap`: each row's normalised mid-exposure time, and that minus t_s;
* `integral`: (B, 1, H, W) sum of polarities from each row's own time to t_s (negative before it).

Flow branch: a U-Net on the split stack predicts the flow from t_s to the window's start and end;
scaled by each row's time offset (constant velocity), each back-warps the RS image; a second U-Net
refines the GS-to-RS flow from the two warps, their flows, the RS image and the time map.
Synthesis branch: a per-bin event encoder and a bidirectional ConvLSTM at quarter resolution, an
attention block conditioned on the image and time map, and a fusion U-Net predicting a log-intensity
residual on top of Eq. 4 (log I_RS + C * `integral`, the signed event sum from each row's time to
t_s, with C learned): the synthesis image, which restores what the flow cannot (occlusions).
The LSTM's state after every prefix of bins (forward) and every suffix (backward) does not depend
on t_s, so `prepare` computes them once per frame and `at_time` only picks the split at t_s.
Refine: an attention U-Net gives a mask m and a residual r: I = m * I_flow + (1 - m) * I_syn + r.
With `floor` (issue 28), Eq. 4's own image I_phys (the synthesis branch without its learned residual) is a
third candidate: softmax weights (w_flow, w_syn, w_phys) per pixel and I = sum(w * I) + r. A new network starts
with w_phys near 1 and r = 0, i.e. as Eq. 4, and learns where the branches are worth more than physics; where
they are unsure (occlusions, the far end of the readout) it can fall back to it instead of averaging errors.
The U-Nets' receptive field is about 2 * 12 * 2**depth px (about 100 px at depth 3), which covers the 40 px
skews of the public benchmarks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from inference.layers import ChannelAttention, ConvLSTMCell, UNet, backward_warp

__all__ = ["MODEL_FORMAT", "MODEL_SIZES", "EvUnroll", "EvUnrollConfig", "with_floor"]

_LOG_EPS = 1.0 / 255.0
# The calling convention of prepare / at_time; `Unroller` refuses exports of another version.
MODEL_FORMAT = 2


@dataclass(frozen=True)
class EvUnrollConfig:
    """Network size: the public design is width 32, depth 3 (~27 M parameters); ours defaults small."""

    channels: int = 1
    width: int = 8
    depth: int = 3
    bins: int = 16
    deblur: bool = True
    floor: bool = True  # Eq. 4 as a third refine candidate; False: the paper's two-way mask (older models)

    def to_dict(self) -> dict:
        return asdict(self)


# The family of sizes that training and the model cards name. A new size is one entry here. `small` is
# the CPU size bundled today (0.62 M parameters, ~0.3 s per GS frame at 640x360 on 2 cores); `large`
# (3.8 M) is the GPU-trained one, bundled only when it beats `small` within the 1 s CPU budget.
MODEL_SIZES = {
    "small": EvUnrollConfig(width=8, depth=3),
    "medium": EvUnrollConfig(width=12, depth=3),
    "large": EvUnrollConfig(width=20, depth=3),
}


class EvUnroll(nn.Module):
    def __init__(self, config: EvUnrollConfig = EvUnrollConfig()) -> None:  # noqa: B008 - frozen dataclass
        super().__init__()
        c, w, d, n = config.channels, config.width, config.depth, config.bins
        self.channels, self.bins, self.depth, self.use_deblur = c, n, d, config.deblur
        self.deblur = UNet(c + n, c, w, d)
        self.flow_net = UNet(n, 4, w, d)
        self.flow_refine = UNet(2 * c + 4 + c + 2, 2, w, d)
        # Two stride-2 convolutions: the recurrent part runs at quarter resolution, where it is cheap.
        self.encoder = nn.Sequential(nn.Conv2d(1, w, 3, stride=2, padding=1), nn.LeakyReLU(0.1, inplace=True),
                                     nn.Conv2d(w, w, 3, stride=2, padding=1), nn.LeakyReLU(0.1, inplace=True))
        self.lstm_forward = ConvLSTMCell(w, w)
        self.lstm_backward = ConvLSTMCell(w, w)
        self.attention = ChannelAttention(2 * w, c + 2)
        self.fusion = UNet(2 * w + c + 3, c, w, d)
        self.contrast = nn.Parameter(torch.tensor(0.25))  # Eq. 4's C, learned
        self.use_floor = config.floor
        candidates = 3 if config.floor else 2  # refine's inputs: the candidates, the RS image, tmap (2), integral
        self.refine = UNet(candidates * c + c + 3, c + (3 if config.floor else 1), w, d)
        if config.floor:  # start as Eq. 4: the physics logit ahead, no residual
            with torch.no_grad():
                self.refine.tail.weight.mul_(0.1)
                self.refine.tail.bias.zero_()
                self.refine.tail.bias[2] = 3.0
                self.refine.tail.weight[3:].zero_()
        self.log_eps = _LOG_EPS
        self.format_version = MODEL_FORMAT
        self.config_dict = {"channels": c, "width": w, "depth": d, "bins": n, "deblur": int(config.deblur),
                            "floor": int(config.floor)}

    # --- per frame (independent of the target time) ----------------------------------------------
    @torch.jit.export
    def prepare(self, rs: torch.Tensor, stack: torch.Tensor, row_stack: torch.Tensor) -> tuple[torch.Tensor,
                                                                                              torch.Tensor]:
        """(RS image after deblurring (B, C, H, W), LSTM memory (B, 2 * (bins + 1), F, H/4, W/4)).

        Memory index k < bins + 1 is the forward state after bins 0..k-1; index bins + 1 + k the
        backward state after bins bins-1..k. H and W must be multiples of 4 (`forward` pads).
        """
        if self.use_deblur:
            rs = torch.clamp(rs + self.deblur(torch.cat([rs, row_stack], dim=1)), 0.0, 1.0)
        b, n, h, w = stack.shape
        feats = self.encoder(stack.reshape(b * n, 1, h, w))
        feats = feats.reshape(b, n, feats.shape[1], feats.shape[2], feats.shape[3])
        zero = torch.zeros_like(feats[:, 0])
        hf, cf = zero, zero
        forward_states = [hf]
        for k in range(n):
            hf, cf = self.lstm_forward(feats[:, k], hf, cf)
            forward_states.append(hf)
        hb, cb = zero, zero
        backward_states = [hb]
        for k in range(n - 1, -1, -1):
            hb, cb = self.lstm_backward(feats[:, k], hb, cb)
            backward_states.append(hb)
        backward_states.reverse()  # index k: after bins n-1..k (index n: nothing yet)
        return rs, torch.stack(forward_states + backward_states, dim=1)

    # --- per target time ---------------------------------------------------------------------------
    @torch.jit.export
    def at_time(self, rs: torch.Tensor, memory: torch.Tensor, split: torch.Tensor, tmap: torch.Tensor,
                integral: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(full output, flow-branch image, synthesis-branch image), each (B, C, H, W) in [0, 1].

        `target`: (B,) normalised target time t_s in [0, 1].
        """
        i_flow = self.flow_branch(rs, split, tmap, target)[0]
        i_syn = self.synthesis_branch(rs, memory, tmap, integral, target)
        return self.combine(i_flow, i_syn, rs, tmap, integral), i_flow, i_syn

    @torch.jit.export
    def physics(self, rs: torch.Tensor, integral: torch.Tensor) -> torch.Tensor:
        """Eq. 4 with the learned C: exp(log I_RS + C * integral), in [0, 1]."""
        eps = self.log_eps
        return torch.clamp(torch.exp(torch.log(rs + eps) + self.contrast * integral) - eps, 0.0, 1.0)

    @torch.jit.export
    def combine(self, i_flow: torch.Tensor, i_syn: torch.Tensor, rs: torch.Tensor, tmap: torch.Tensor,
                integral: torch.Tensor) -> torch.Tensor:
        """The refine module: I = w_flow * I_flow + w_syn * I_syn (+ w_phys * I_phys) + r, in [0, 1]."""
        if self.use_floor:
            i_phys = self.physics(rs, integral)
            out = self.refine(torch.cat([i_flow, i_syn, i_phys, rs, tmap, integral], dim=1))
            weights = torch.softmax(out[:, :3], dim=1)
            mixed = weights[:, :1] * i_flow + weights[:, 1:2] * i_syn + weights[:, 2:3] * i_phys
            return torch.clamp(mixed + out[:, 3:], 0.0, 1.0)
        out = self.refine(torch.cat([i_flow, i_syn, rs, tmap, integral], dim=1))
        mask = torch.sigmoid(out[:, :1])
        return torch.clamp(mask * i_flow + (1.0 - mask) * i_syn + out[:, 1:], 0.0, 1.0)

    @torch.jit.export
    def flow_branch(self, rs: torch.Tensor, split: torch.Tensor, tmap: torch.Tensor,
                    target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(flow-based GS image, the GS-to-RS flow it used (B, 2, H, W)); training regularises the flow."""
        flows = self.flow_net(split)
        to_start, to_end = flows[:, :2], flows[:, 2:]
        row_time = tmap[:, :1]  # normalised time of each row
        t = target.view(-1, 1, 1, 1)
        # Constant velocity: the flow from t_s to a row's time scales with the time between them.
        scale_start = (t - row_time) / torch.clamp(t, min=1e-3)
        scale_end = (row_time - t) / torch.clamp(1.0 - t, min=1e-3)
        flow_a, flow_b = to_start * scale_start, to_end * scale_end
        warp_a, warp_b = backward_warp(rs, flow_a), backward_warp(rs, flow_b)
        # Each row uses the flow on its own side of t_s; the refine net corrects both.
        before = (row_time < t).to(rs.dtype)
        flow = before * flow_a + (1.0 - before) * flow_b
        delta = self.flow_refine(torch.cat([warp_a, warp_b, flow_a, flow_b, rs, tmap], dim=1))
        final = flow + delta
        return backward_warp(rs, final), final

    @torch.jit.export
    def synthesis_branch(self, rs: torch.Tensor, memory: torch.Tensor, tmap: torch.Tensor, integral: torch.Tensor,
                         target: torch.Tensor) -> torch.Tensor:
        n = self.bins
        b = memory.shape[0]
        # Bins before t_s feed the forward LSTM, the rest the backward one: pick each item's states.
        split_bin = torch.clamp((target * n).round().long(), 0, n)
        items = torch.arange(b, device=memory.device)
        hf = memory[items, split_bin]
        hb = memory[items, n + 1 + split_bin]
        h, w = rs.shape[2], rs.shape[3]
        small = F.interpolate(torch.cat([rs, tmap], dim=1), size=(hf.shape[2], hf.shape[3]), mode="area")
        fused = self.attention(torch.cat([hf, hb], dim=1), small)
        fused = F.interpolate(fused, size=(h, w), mode="bilinear", align_corners=False)
        log_residual = self.fusion(torch.cat([fused, rs, tmap, integral], dim=1))
        eps = self.log_eps
        log_gs = torch.log(rs + eps) + self.contrast * integral + log_residual
        return torch.clamp(torch.exp(log_gs) - eps, 0.0, 1.0)


    def forward(self, rs: torch.Tensor, stack: torch.Tensor, row_stack: torch.Tensor, split: torch.Tensor,
                tmap: torch.Tensor, integral: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """One target time per batch item: (B, C, H, W) in [0, 1]; H and W padded to 2**depth inside."""
        multiple = max(1 << self.depth, 4)
        h, w = rs.shape[2], rs.shape[3]
        ph, pw = (multiple - h % multiple) % multiple, (multiple - w % multiple) % multiple
        if ph > 0 or pw > 0:
            pad = [0, pw, 0, ph]
            rs = F.pad(rs, pad, mode="replicate")
            stack = F.pad(stack, pad, mode="replicate")
            row_stack = F.pad(row_stack, pad, mode="replicate")
            split = F.pad(split, pad, mode="replicate")
            tmap = F.pad(tmap, pad, mode="replicate")
            integral = F.pad(integral, pad, mode="replicate")
        base, memory = self.prepare(rs, stack, row_stack)
        out, _, _ = self.at_time(base, memory, split, tmap, integral, target)
        return out[:, :, :h, :w]


def with_floor(weights: dict, config: EvUnrollConfig) -> dict:
    """A two-way-mask network's weights as a `floor` network's, behaving as before until trained.

    The refine U-Net's first convolution gets zero weights for the new Eq. 4 input; its last gives the old
    mask logit to the flow candidate, 0 to the synthesis one (softmax of (m, 0) is (sigmoid(m), 1 - sigmoid(m)))
    and a physics logit of bias -2 and zero weights, which training then raises where physics is better.
    """
    c = config.channels
    out = dict(weights)
    head = weights["refine.head.0.weight"]  # (F, 3c + 3, 3, 3): [flow, syn, rs, tmap(2), integral]
    zeros = torch.zeros_like(head[:, :c])
    out["refine.head.0.weight"] = torch.cat([head[:, :2 * c], zeros, head[:, 2 * c:]], dim=1)
    tail_w, tail_b = weights["refine.tail.weight"], weights["refine.tail.bias"]  # (1 + c): [mask, residual]
    blank_w, blank_b = torch.zeros_like(tail_w[:1]), torch.zeros_like(tail_b[:1])
    out["refine.tail.weight"] = torch.cat([tail_w[:1], blank_w, blank_w, tail_w[1:]], dim=0)
    out["refine.tail.bias"] = torch.cat([tail_b[:1], blank_b, blank_b - 2.0, tail_b[1:]], dim=0)
    return out
