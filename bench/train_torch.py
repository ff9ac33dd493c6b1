#!/usr/bin/env python3
"""Benchmark-only PyTorch twin of taco's trainer (trainer/src/models.rs, lmp.rs, tacorl.rs,
cql.rs): the same networks, losses and update order, built from the same resolved config JSON,
timed at the same batch size on synthetic batches of the same shapes. `taco bench train` runs
it with the full torch wheel of `make bench-setup` and compares samples/s with its own update.

Prints one JSON object: {"algorithm", "preset", "batch", "steps", "samples_per_s", ...}.
"""

import argparse
import json
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

KERNELS, STRIDES = (8, 4, 3), (4, 2, 1)
CONT = 6


def conv_out(side, k, s):
    return (side - k) // s + 1


class VisionEncoder(nn.Module):
    def __init__(self, in_ch, h, w, m):
        super().__init__()
        chans = m["vision"]["channels"]
        layers, c = [], in_ch
        for i, out in enumerate(chans):
            layers.append(nn.Conv2d(c, out, KERNELS[i], STRIDES[i]))
            c = out
            h, w = conv_out(h, KERNELS[i], STRIDES[i]), conv_out(w, KERNELS[i], STRIDES[i])
        self.convs = nn.ModuleList(layers)
        self.temperature = nn.Parameter(torch.ones(1))
        cols = torch.arange(w, dtype=torch.float32).repeat(h)
        rows = torch.arange(h, dtype=torch.float32).repeat_interleave(w)
        self.register_buffer("grid", torch.stack([cols, rows], 1))  # [hw, 2]
        self.fc1 = nn.Linear(2 * c, m["vision"]["hidden"])
        self.fc2 = nn.Linear(m["vision"]["hidden"], m["emb_dim"])

    def forward(self, x):
        for conv in self.convs:
            x = F.relu(conv(x))
        n, c = x.shape[0], x.shape[1]
        att = torch.softmax(x.view(n, c, -1) / self.temperature, -1)
        kp = (att @ self.grid).view(n, 2 * c)
        return self.fc2(F.relu(self.fc1(kp)))


class StateEncoder(nn.Module):
    def __init__(self, dim, m):
        super().__init__()
        self.fc1 = nn.Linear(dim, m["state_hidden"])
        self.fc2 = nn.Linear(m["state_hidden"], m["emb_dim"])

    def forward(self, x):
        return self.fc2(F.relu(self.fc1(x)))


class Perceptual(nn.Module):
    def __init__(self, cfg, dims):
        super().__init__()
        m, encs = cfg["model"], []
        self.kinds = []
        for name in cfg["data"]["modalities"]:
            if name.startswith("rgb") or name.startswith("depth"):
                img = cfg["data"]["images"][name]
                ch = 3 if name.startswith("rgb") else 1
                encs.append(VisionEncoder(ch, img["height"], img["width"], m))
                self.kinds.append("image")
            else:
                encs.append(StateEncoder(dims[name], m))
                self.kinds.append("state")
        self.encs = nn.ModuleList(encs)
        self.emb_dim = m["emb_dim"] * len(encs)

    def forward(self, obs):
        parts = []
        for enc, kind, x in zip(self.encs, self.kinds, obs):
            if kind == "image":
                lead = x.shape[:-3]
                parts.append(enc(x.reshape(-1, *x.shape[-3:])).view(*lead, -1))
            else:
                parts.append(enc(x))
        return torch.cat(parts, -1)


def mlp(dims, act, last_act):
    layers = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if last_act or i + 2 < len(dims):
            layers.append(act())
    return nn.Sequential(*layers)


class GoalEncoder(nn.Module):
    def __init__(self, e, m):
        super().__init__()
        self.net = mlp([e, m["goal_hidden"], m["goal_hidden"], m["goal_dim"]], nn.ReLU, False)

    def forward(self, x):
        return self.net(x)


class PlanRecognition(nn.Module):
    def __init__(self, e, max_window, m):
        super().__init__()
        t = m["transformer"]
        d = (e + t["heads"] - 1) // t["heads"] * t["heads"]
        self.pad = d - e
        self.pos = nn.Embedding(max_window, d)
        layer = nn.TransformerEncoderLayer(d, t["heads"], t["ffn"], t["dropout"], batch_first=True)
        self.enc = nn.TransformerEncoder(layer, t["layers"], enable_nested_tensor=False)
        self.drop = nn.Dropout(t["dropout"])
        self.fc = nn.Linear(d, t["fc_hidden"])
        self.mean = nn.Linear(t["fc_hidden"], m["plan_dim"])
        self.std = nn.Linear(t["fc_hidden"], m["plan_dim"])

    def forward(self, emb):
        if self.pad:
            emb = F.pad(emb, (0, self.pad))
        x = self.drop(emb + self.pos(torch.arange(emb.shape[1])))
        x = self.fc(self.enc(x)).mean(1)
        return self.mean(x), F.softplus(self.std(x)) + 1e-4


class PlanProposal(nn.Module):
    def __init__(self, inp, out, layers, hidden):
        super().__init__()
        self.trunk = mlp([inp] + [hidden] * layers, nn.SiLU, True)
        self.mean = nn.Linear(hidden, out)
        self.log_std = nn.Linear(hidden, out)

    def forward(self, x):
        h = self.trunk(x)
        return self.mean(h).clamp(-9, 9), self.log_std(h).clamp(-5, 2).exp()


def tanh_logp(mean, std, u):
    normal = -0.5 * ((u - mean) / std) ** 2 - std.log() - 0.5 * math.log(2 * math.pi)
    corr = 2 * (math.log(2) - u - F.softplus(-2 * u))
    return (normal - corr).sum(-1)


def rsample(mean, std):
    u = mean + std * torch.randn_like(mean)
    return u.tanh(), tanh_logp(mean, std, u)


def sample_n(mean, std, n):
    with torch.no_grad():
        mean, std = mean.unsqueeze(1), std.unsqueeze(1)
        u = mean + std * torch.randn(mean.shape[0], n, mean.shape[2])
        return u.tanh(), tanh_logp(mean, std, u)


def log_prob(mean, std, z):
    return tanh_logp(mean, std, z.clamp(-0.999, 0.999).atanh())


def kl(qm, qs, pm, ps):
    return (0.5 * ((qs / ps) ** 2 + ((qm - pm) / ps) ** 2 - 1) - (qs / ps).log()).sum(-1)


class ActionDecoder(nn.Module):
    def __init__(self, inp, m):
        super().__init__()
        d = m["decoder"]
        self.rnn = nn.RNN(inp, d["rnn_hidden"], d["rnn_layers"], nonlinearity="relu", batch_first=True)
        heads = CONT * d["mixtures"]
        self.mean = nn.Linear(d["rnn_hidden"], heads)
        self.log_scale = nn.Linear(d["rnn_hidden"], heads)
        self.prob = nn.Linear(d["rnn_hidden"], heads)
        self.gripper = nn.Linear(d["rnn_hidden"], 2)
        self.mix, self.classes, self.lsmin = d["mixtures"], d["classes"], d["log_scale_min"]

    def loss(self, plan, emb, actions):
        b, t, _ = emb.shape
        x = torch.cat([plan.unsqueeze(1).expand(b, t, -1), emb], 2)
        out, _ = self.rnn(x)
        shape = (b, t, CONT, self.mix)
        means, log_s, logits = self.mean(out).view(shape), self.log_scale(out).view(shape), self.prob(out).view(shape)
        a = actions[..., :CONT].unsqueeze(-1)
        log_s = log_s.clamp(min=self.lsmin)
        c = a - means
        inv = torch.exp(-log_s)
        half = 1.0 / (self.classes - 1)
        plus_in, min_in = inv * (c + half), inv * (c - half)
        cdf_delta = torch.sigmoid(plus_in) - torch.sigmoid(min_in)
        log_cdf_plus = plus_in - F.softplus(plus_in)
        log_one_minus = -F.softplus(min_in)
        mid = inv * c
        log_pdf_mid = mid - log_s - 2 * F.softplus(mid)
        inner_inner = torch.where(cdf_delta > 1e-5, cdf_delta.clamp(min=1e-12).log(), log_pdf_mid - math.log((self.classes - 1) / 2))
        inner = torch.where(a > 1 - 1e-3, log_one_minus, inner_inner)
        lp = torch.where(a < -1 + 1e-3, log_cdf_plus, inner) + F.log_softmax(logits, -1)
        nll = -torch.logsumexp(lp, -1).sum(-1).mean()
        target = (actions[..., CONT] > 0).long().view(-1)
        ce = F.cross_entropy(self.gripper(out).view(-1, 2), target)
        return nll, ce


class Lmp(nn.Module):
    def __init__(self, cfg, dims):
        super().__init__()
        m = cfg["model"]
        self.perceptual = Perceptual(cfg, dims)
        e = self.perceptual.emb_dim
        self.goal = GoalEncoder(e, m)
        self.recognition = PlanRecognition(e, cfg["data"]["max_window"], m)
        self.proposal = PlanProposal(e + m["goal_dim"], m["plan_dim"], m["prior_layers"], m["prior_hidden"])
        self.decoder = ActionDecoder(m["plan_dim"] + e, m)
        self.cfg = cfg

    def loss(self, obs, actions):
        emb = self.perceptual(obs)
        t = emb.shape[1]
        qm, qs = self.recognition(emb)
        pm, ps = self.proposal(torch.cat([emb[:, 0], self.goal(emb[:, t - 1])], -1))
        a = self.cfg["lmp"]["kl_alpha"]
        kl_bal = a * kl(qm.detach(), qs.detach(), pm, ps).mean() + (1 - a) * kl(qm, qs, pm.detach(), ps.detach()).mean()
        z, _ = rsample(qm, qs)
        nll, ce = self.decoder.loss(z, emb[:, : t - 1], actions[:, : t - 1])
        return kl_bal * self.cfg["lmp"]["kl_beta"] + nll + ce * self.cfg["lmp"]["gripper_weight"]


class Actor(nn.Module):
    def __init__(self, cfg, dims, out):
        super().__init__()
        m = cfg["model"]
        self.perceptual = Perceptual(cfg, dims)
        e = self.perceptual.emb_dim
        self.goal = GoalEncoder(e, m)
        self.proposal = PlanProposal(e + m["goal_dim"], out, m["prior_layers"], m["prior_hidden"])

    def forward(self, s, g):
        return self.proposal(torch.cat([self.perceptual(s), self.goal(self.perceptual(g))], -1))


class Critic(nn.Module):
    def __init__(self, cfg, dims, action):
        super().__init__()
        m = cfg["model"]
        self.perceptual = Perceptual(cfg, dims)
        e = self.perceptual.emb_dim
        self.goal = GoalEncoder(e, m)
        self.trunk = mlp([e + m["goal_dim"] + action] + [m["critic_hidden"]] * m["critic_layers"], nn.SiLU, True)
        self.out = nn.Linear(m["critic_hidden"], 1)

    def features(self, s, g):
        return torch.cat([self.perceptual(s), self.goal(self.perceptual(g))], -1)

    def q(self, f, a):
        if a.dim() == 3:
            f = f.unsqueeze(1).expand(-1, a.shape[1], -1)
        return self.out(self.trunk(torch.cat([f, a], -1))).squeeze(-1)


def clip_step(opt, params, loss, clip):
    opt.zero_grad()
    loss.backward()
    if clip is not None:
        torch.nn.utils.clip_grad_norm_(params, clip)
    opt.step()


class TacoRl:
    def __init__(self, cfg, dims):
        m, rl = cfg["model"], cfg["rl"]
        self.cfg, self.rl = cfg, rl
        lmp = Lmp(cfg, dims)
        self.perceptual, self.recognition, self.decoder = lmp.perceptual, lmp.recognition, lmp.decoder
        for p in list(self.perceptual.parameters()) + list(self.recognition.parameters()):
            p.requires_grad_(False)
        self.actor = Actor(cfg, dims, m["plan_dim"])
        self.q1, self.q2 = Critic(cfg, dims, m["plan_dim"]), Critic(cfg, dims, m["plan_dim"])
        self.tq1, self.tq2 = Critic(cfg, dims, m["plan_dim"]), Critic(cfg, dims, m["plan_dim"])
        self.tq1.load_state_dict(self.q1.state_dict())
        self.tq2.load_state_dict(self.q2.state_dict())
        for p in list(self.tq1.parameters()) + list(self.tq2.parameters()):
            p.requires_grad_(False)
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.log_alpha_prime = torch.zeros(1, requires_grad=True)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=rl["alpha_lr"])
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=rl["actor_lr"])
        self.opt_q1 = torch.optim.Adam(self.q1.parameters(), lr=rl["critic_lr"])
        self.opt_q2 = torch.optim.Adam(self.q2.parameters(), lr=rl["critic_lr"])
        self.opt_ap = torch.optim.Adam([self.log_alpha_prime], lr=rl["critic_lr"])
        self.opt_dec = torch.optim.Adam(self.decoder.parameters(), lr=rl["decoder_lr"])
        self.perceptual.eval()
        self.recognition.eval()

    def step(self, obs, actions, goal, reward, bc):
        rl, n = self.rl, self.rl["n_action_samples"]
        t = obs[0].shape[1]
        s = [x[:, 0] for x in obs]
        s_next = [x[:, t - 1] for x in obs]
        with torch.no_grad():
            emb = self.perceptual(obs)
            qm, qs = self.recognition(emb)
            z_data, _ = rsample(qm, qs)
        pm, ps = self.actor(s, goal)
        z_pi, logp = rsample(pm, ps)
        alpha_loss = -(self.log_alpha * (logp.detach() + rl["target_entropy"])).mean()
        clip_step(self.opt_alpha, [self.log_alpha], alpha_loss, None)
        alpha = self.log_alpha.exp().detach()
        if bc:
            actor_loss = (alpha * logp - log_prob(pm, ps, z_data)).mean()
        else:
            qn = torch.min(self.q1.q(self.q1.features(s, goal), z_pi), self.q2.q(self.q2.features(s, goal), z_pi))
            actor_loss = (alpha * logp - qn).mean()
        with torch.no_grad():
            nm, ns = self.actor(s_next, goal)
            z_next, logp_next = rsample(nm, ns)
            target = torch.min(self.tq1.q(self.tq1.features(s_next, goal), z_next), self.tq2.q(self.tq2.features(s_next, goal), z_next))
            if not rl["deterministic_backup"]:
                target = target - alpha * logp_next
            b = z_data.shape[0]
            rand = torch.rand(b, n, z_data.shape[1]) * 2 - 1
            rand_ld = z_data.shape[1] * math.log(0.5)
            cur = sample_n(pm.detach(), ps.detach(), n)
            nxt = sample_n(nm, ns, n)
            y = reward * rl["reward_scale"] + (1 - reward) * rl["discount"] * target
        clip_step(self.opt_actor, self.actor.parameters(), actor_loss, rl["clip_grad"])
        losses, cons = [], []
        for critic in (self.q1, self.q2):
            f = critic.features(s, goal)
            qd = critic.q(f, z_data)
            bell = F.mse_loss(qd, y)
            cat = torch.cat([critic.q(f, rand) - rand_ld, critic.q(f, cur[0]) - cur[1], critic.q(f, nxt[0]) - nxt[1]], 1)
            lse = rl["temp"] * torch.logsumexp(cat / rl["temp"], 1).mean()
            losses.append(bell)
            cons.append((lse - qd.mean()) * rl["conservative_weight"])
        if rl["with_lagrange"]:
            ap = self.log_alpha_prime.exp().clamp(0, 1e6)
            ap_loss = -(ap * ((cons[0].detach() - rl["lagrange_threshold"]) + (cons[1].detach() - rl["lagrange_threshold"]))).sum() * 0.5
            clip_step(self.opt_ap, [self.log_alpha_prime], ap_loss, None)
            w = ap.detach()
            cons = [((c - rl["lagrange_threshold"]) * w).sum() for c in cons]
        clip_step(self.opt_q1, self.q1.parameters(), losses[0] + cons[0], rl["clip_grad"])
        clip_step(self.opt_q2, self.q2.parameters(), losses[1] + cons[1], rl["clip_grad"])
        with torch.no_grad():
            for tgt, src in ((self.tq1, self.q1), (self.tq2, self.q2)):
                for pt, p in zip(tgt.parameters(), src.parameters()):
                    pt.lerp_(p, rl["tau"])
        if rl["finetune_decoder"]:
            nll, ce = self.decoder.loss(z_data, emb[:, : t - 1], actions[:, : t - 1])
            clip_step(self.opt_dec, self.decoder.parameters(), nll + ce * self.cfg["lmp"]["gripper_weight"], None)


def synthetic(cfg, dims, b, t):
    obs = []
    for name in cfg["data"]["modalities"]:
        if name.startswith("rgb") or name.startswith("depth"):
            img = cfg["data"]["images"][name]
            ch = 3 if name.startswith("rgb") else 1
            obs.append(torch.rand(b, t, ch, img["height"], img["width"]) * 2 - 1)
        else:
            obs.append(torch.randn(b, t, dims[name]))
    actions = torch.rand(b, t, 7) * 2 - 1
    actions[..., 6] = torch.where(actions[..., 6] > 0, 1.0, -1.0)
    goal = [x[:, -1].clone() for x in obs]
    reward = (torch.rand(b) < 0.27).float()
    return obs, actions, goal, reward


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True, help="resolved taco config JSON")
    ap.add_argument("--algorithm", choices=["lmp", "tacorl"], required=True)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--robot-obs", type=int, default=15)
    ap.add_argument("--scene-obs", type=int, default=24)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = json.load(open(args.config))
    dims = {"robot_obs": args.robot_obs, "scene_obs": args.scene_obs}
    b, t = cfg["data"]["batch_size"], cfg["data"]["max_window"]
    obs, actions, goal, reward = synthetic(cfg, dims, b, t)
    if args.algorithm == "lmp":
        model = Lmp(cfg, dims)
        opt = torch.optim.Adam(model.parameters(), lr=cfg["lmp"]["lr"])

        def step():
            clip_step(opt, None, model.loss(obs, actions), None)
    else:
        learner = TacoRl(cfg, dims)

        def step():
            learner.step(obs, actions, goal, reward, bc=False)

    for _ in range(args.warmup):
        step()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        step()
    wall = time.perf_counter() - t0
    print(json.dumps({
        "algorithm": args.algorithm, "preset": cfg["preset"], "batch": b, "steps": args.steps,
        "seconds": wall, "samples_per_s": args.steps * b / wall, "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }))


if __name__ == "__main__":
    main()
