import sys

from lego.commands.cli import main

sys.exit(main())
