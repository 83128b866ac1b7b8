"""Episode files: one MCAP per scene, the canonical raw record of sim and real data.

Every later stage (shards, manifests, evaluation) reads episodes and nothing else, and the
real-data ingester writes them with the same ``EpisodeWriter``, so sim and real data cannot
differ in layout. The package has one module per job:

- ``schema``: the channels, their encodings and the time scheme (what a file contains),
  including the optional per-frame depth, segmentation and capture configuration of schema 2;
- ``types``: ``Episode``, ``EpisodeImage``, ``EpisodeError`` (what reading gives back);
- ``contacts``: ``Contacts`` / ``ContactTable`` and ``check_contacts``, the one check of
  contact labels, run by the writer and the reader alike;
- ``writer``: ``EpisodeWriter``, atomic (``<path>.partial-<pid>``, renamed on a clean exit),
  so a file at ``path`` is always a finished episode and ``is_complete_episode`` is the
  cheap resume check;
- ``mcap_records``: the MCAP record parser the reader runs on;
- ``reader``: ``read_episode`` (strict: a defect raises ``EpisodeError`` naming the file and
  the channel/field), ``is_complete_episode`` and ``read_producer``.

Import from here (``from lapp_data.episode import EpisodeWriter``); the modules are the
layout, these names the interface.
"""

from lapp_data.episode.contacts import ContactColumns, Contacts, ContactTable
from lapp_data.episode.reader import is_complete_episode, read_episode, read_producer
from lapp_data.episode.schema import EPISODE_SCHEMA_VERSION, SEGMENTATION_ROBOT
from lapp_data.episode.types import Episode, EpisodeError, EpisodeImage, ImageFormat
from lapp_data.episode.writer import EpisodeWriter

__all__ = [
    "ContactColumns", "ContactTable", "Contacts", "EPISODE_SCHEMA_VERSION", "Episode", "EpisodeError", "EpisodeImage",
    "EpisodeWriter", "ImageFormat", "SEGMENTATION_ROBOT", "is_complete_episode", "read_episode", "read_producer",
]
