"""The world (`world.World`, compiled, over B environments) and its PettingZoo and Gymnasium faces."""
