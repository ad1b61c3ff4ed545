"""Child process of the push test: ``kisa-annotate`` with --push_to_hub, HF_ENDPOINT already set.

RepoCard.validate posts to a hard-coded public URL (unreachable here); the commit route of the
loopback hub still receives and stores the card. Usage: python _annotate_push_child.py ARGS...
"""

import sys

from huggingface_hub import repocard

repocard.RepoCard.validate = lambda self, repo_type=None: None

from kisa_lerobot.commands.annotate import main  # noqa: E402

sys.argv = ["kisa-annotate", *sys.argv[1:]]
main()
