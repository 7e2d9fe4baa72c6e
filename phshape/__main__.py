"""``python -m phshape``."""

from phshape.cli import main

if __name__ == "__main__":
    main()
