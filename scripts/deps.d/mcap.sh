# Recording tests (tests/tests/recording_mcap.rs): the Python MCAP reader, its protobuf decoder and
# Foxglove's precompiled protobuf schemas, the independent peers that read our recordings back.
if ! python3 -c "import mcap, mcap_protobuf, foxglove_schemas_protobuf" >/dev/null 2>&1; then
    python3 -m pip install -q --disable-pip-version-check --root-user-action=ignore \
        "mcap==1.6.0" "mcap-protobuf-support==0.6.0" "foxglove-schemas-protobuf==0.4.0" >/dev/null
fi
