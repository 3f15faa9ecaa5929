"""``python -m torchbundle``: the command line, :func:`torchbundle.app.main.main`."""
from .app.main import main

if __name__ == "__main__":
    main()
