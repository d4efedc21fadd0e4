import sys

from advirl.help_speedup import apply_if_asked
from advirl.tracking import quiet_mlflow

apply_if_asked(sys.argv[1:])
quiet_mlflow()

from advirl.app import main  # noqa: E402

main()
