"""ringworld's config members (Hydra reads them as ``pkg://ringworld.conf``)."""
