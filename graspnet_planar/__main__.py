"""``python -m graspnet_planar`` runs the command-line interface."""

from graspnet_planar.cli import main

if __name__ == "__main__":
    main()
