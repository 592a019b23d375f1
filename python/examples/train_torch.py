"""Train a small PyTorch model on `mmntp.prepare` output and score it with `mmntp.evaluate`.

    python examples/train_torch.py RECORDINGS_DIR [--format highd] [--epochs 30]

The model is a plain MLP from the 15 x 18 normalised inputs to 25 future positions with one
mode and a learnt per-step Gaussian; it is scored by the same metric code as mmntp's own
model (`mmntp evaluate`), CV beside it.
"""

import argparse

import numpy as np
import torch

import mmntp


def positions(split):
    """Future positions [lat, long] (metres): the cumulative sum of the displacements."""
    return np.cumsum(split["targets"], axis=1)


class Mlp(torch.nn.Module):
    def __init__(self, obs, features, steps, hidden=64):
        super().__init__()
        self.steps = steps
        self.net = torch.nn.Sequential(
            torch.nn.Flatten(), torch.nn.Linear(obs * features, hidden), torch.nn.ReLU(),
            torch.nn.Linear(hidden, steps * 2))
        # log sigma per step and axis, learnt with the Gaussian NLL.
        self.log_sigma = torch.nn.Parameter(torch.zeros(steps, 2))

    def forward(self, x):
        return self.net(x).view(-1, self.steps, 2)


def train(dataset, epochs=30, seed=0):
    """Fits the MLP on the train split; returns the model and the loss per epoch."""
    torch.manual_seed(seed)
    train = dataset.split("train")
    x = torch.tensor(train["inputs_normalised"])
    y = torch.tensor(positions(train))
    model = Mlp(x.shape[1], x.shape[2], y.shape[1])
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(epochs):
        optimiser.zero_grad()
        mean = model(x)
        sigma = model.log_sigma.exp()
        nll = (((y - mean) / sigma) ** 2 / 2 + model.log_sigma).mean()
        nll.backward()
        optimiser.step()
        losses.append(float(nll))
    return model, losses


def predictions(model, split):
    """mmntp's prediction arrays for one mode: probability 1, means, diagonal covariances."""
    with torch.no_grad():
        mean = model(torch.tensor(split["inputs_normalised"])).double().numpy()
        var = (2 * model.log_sigma.double()).exp().numpy()
    n, steps = mean.shape[:2]
    cov = np.zeros((n, 1, steps, 2, 2))
    cov[:, 0, :, 0, 0] = var[:, 0]
    cov[:, 0, :, 1, 1] = var[:, 1]
    return {"probabilities": np.ones((n, 1)), "means": mean[:, None], "covariances": cov}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings")
    parser.add_argument("--format", default=None)
    parser.add_argument("--epochs", type=int, default=30)
    args = parser.parse_args(argv)
    dataset = mmntp.prepare(args.recordings, format=args.format)
    model, losses = train(dataset, epochs=args.epochs)
    print(f"training NLL {losses[0]:.3f} -> {losses[-1]:.3f}")
    # Table III is on the val split, as `mmntp evaluate --data` scores it.
    val = predictions(model, dataset.split("val")) if dataset.counts["val"] else None
    scored = mmntp.evaluate(predictions(model, dataset.split("test")), dataset, name="TorchMLP",
                            validation=val)
    print(scored["tables"])
    return scored, losses


if __name__ == "__main__":
    main()
