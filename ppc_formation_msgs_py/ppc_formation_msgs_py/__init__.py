"""ppc-formation's message conventions, defined once: topic names (`topics`), QoS profiles
(`qos`), frame names (`frames`) and numpy<->message converters (`convert`). Only standard
common_interfaces types are used, so every bag tool and viewer can read our topics."""
