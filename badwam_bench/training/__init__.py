"""Training: behaviour cloning and adversarial fine-tuning of WAMs, the purifier's training, universal perturbations."""
