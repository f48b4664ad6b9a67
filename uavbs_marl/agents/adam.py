"""Adam for the torch learners: torch's own update (`torch.optim.adam.adam`), without `torch.optim.Optimizer`.

Why not `torch.optim.Adam` itself: in torch 2.13 its `step()` imports TorchDynamo, torch.compile's tracer (with
sympy), on the first call whatever the model (`Optimizer._use_grad` imports `torch._dynamo`; `zero_grad`,
`state_dict` and `add_param_group` are wrapped in `torch._disable_dynamo`, which imports it too). That is 1.8 s of
CPU in every process that trains a network here, for a compiler this project never uses: a sweep of short runs, a
Tune trial, each paid it. The update is torch's function with the arguments `torch.optim.Adam.step` passes it, so
the parameters are bit-identical to torch.optim.Adam's (tests/test_dqn.py checks it step by step, fused and not),
and `state_dict()` has torch's layout.
"""

from __future__ import annotations

import torch
from torch.optim.adam import adam


class Adam:
    """Adam over one group of parameters (betas 0.9, 0.999; no weight decay, no amsgrad). `param_groups[0]["lr"]`
    is the step size, set by the learner's schedule before each step, as with torch.optim.Adam."""

    def __init__(self, params, lr: float, eps: float = 1e-8, fused: bool | None = None):
        self.params = list(params)
        self.param_groups = [{"params": self.params, "lr": lr, "betas": (0.9, 0.999), "eps": eps, "fused": fused}]
        self.state: dict[int, dict[str, torch.Tensor]] = {}  # by the parameter's index, made at its first step

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    def _new_state(self, p: torch.Tensor) -> dict[str, torch.Tensor]:
        # as torch.optim.Adam._init_group makes it: the fused kernel's step count lives on the parameter's device
        fused = bool(self.param_groups[0]["fused"])
        step = (torch.zeros((), dtype=torch.float32, device=p.device) if fused
                else torch.tensor(0.0, dtype=torch.float32, device="cpu"))
        return {"step": step, "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}

    @torch.no_grad()
    def step(self) -> None:
        group = self.param_groups[0]
        live = [(i, p) for i, p in enumerate(self.params) if p.grad is not None]
        states = [self.state.setdefault(i, self._new_state(p)) for i, p in live]
        beta1, beta2 = group["betas"]
        adam([p for _, p in live], [p.grad for _, p in live], [s["exp_avg"] for s in states],
             [s["exp_avg_sq"] for s in states], [], [s["step"] for s in states], foreach=None, capturable=False,
             differentiable=False, fused=group["fused"], grad_scale=None, found_inf=None,
             has_complex=any(torch.is_complex(p) for _, p in live), decoupled_weight_decay=False, amsgrad=False,
             beta1=beta1, beta2=beta2, lr=group["lr"], weight_decay=0.0, eps=group["eps"], maximize=False)

    def state_dict(self) -> dict:
        """torch's layout: {"state": {index: {step, exp_avg, exp_avg_sq}}, "param_groups": [{..., "params"}]}."""
        group = {k: v for k, v in self.param_groups[0].items() if k != "params"}
        return {"state": {i: dict(s) for i, s in self.state.items()},
                "param_groups": [{**group, "params": list(range(len(self.params)))}]}

    def load_state_dict(self, d: dict) -> None:
        groups = d["param_groups"]
        if len(groups) != 1 or len(groups[0]["params"]) != len(self.params):
            raise ValueError(f"the optimizer state is for {[len(g['params']) for g in groups]} parameters, "
                             f"this learner has {len(self.params)}")
        state = {}
        for i, s in d["state"].items():
            p = self.params[int(i)]
            if s["exp_avg"].shape != p.shape:
                raise ValueError(f"the optimizer state of parameter {i} has shape {tuple(s['exp_avg'].shape)}, "
                                 f"the parameter {tuple(p.shape)}")
            fresh = self._new_state(p)
            state[int(i)] = {k: v.detach().to(fresh[k].device, fresh[k].dtype).clone() for k, v in s.items()
                             if k in fresh}
        self.state = state
        self.param_groups[0]["lr"] = groups[0]["lr"]
