//! proto/WIRE.md's layout section is generated from the wire types themselves
//! (serde-reflection traces what serde writes: field order, integer widths, enum
//! variant indices), so the spec cannot drift from the code: this test fails when
//! the file differs from what the types say. `RIG_BLESS_WIRE=1 cargo test -p proto
//! --test wire_doc` rewrites the section after a deliberate change of the protocol
//! (which also bumps `PROTOCOL_MAJOR` and the golden bytes of tests/wire.rs).

use proto::keys::{Keys, Topic};
use proto::*;
use serde_reflection::{ContainerFormat, Format, Registry, Tracer, TracerConfig, VariantFormat};
use std::fmt::Write;

const BEGIN: &str = "<!-- BEGIN GENERATED LAYOUT: proto/tests/wire_doc.rs -->";
const END: &str = "<!-- END GENERATED LAYOUT -->";

fn registry() -> Registry {
    let mut tracer = Tracer::new(TracerConfig::default());
    macro_rules! trace {
        ($($t:ty),*) => {$( tracer.trace_simple_type::<$t>().expect(stringify!($t)); )*};
    }
    // Enums first: tracing a struct explores only one variant of an enum it holds.
    trace!(ClockKind, Role, ControllerKind, SimPhase, RunCommand, AxisPhase, AxisFault, BusState);
    proto::for_each_message!(trace);
    tracer.registry().expect("every traced type is complete")
}

/// A field's type as WIRE.md (and python/rig_wire.py) name it.
fn type_name(f: &Format) -> String {
    match f {
        Format::TypeName(n) => n.clone(),
        Format::Bool => "bool".into(),
        Format::U8 => "u8".into(),
        Format::U32 => "u32".into(),
        Format::U64 => "u64".into(),
        Format::F64 => "f64".into(),
        Format::Seq(inner) => format!("Vec<{}>", type_name(inner)),
        other => panic!("{other:?} is not used by the protocol: document its postcard rule first"),
    }
}

/// How postcard writes a value of this format.
fn on_the_wire(f: &Format, registry: &Registry) -> String {
    match f {
        Format::Bool => "1 byte: 0 or 1".into(),
        Format::U8 => "1 byte".into(),
        Format::U32 => "varint (1–5 bytes)".into(),
        Format::U64 => "varint (1–10 bytes)".into(),
        Format::F64 => "8 bytes, IEEE 754 binary64, little-endian".into(),
        Format::Seq(inner) => format!("varint count, then each element: {}", on_the_wire(inner, registry)),
        Format::TypeName(n) => match &registry[n] {
            ContainerFormat::Enum(_) => format!("varint: variant index (see `{n}`)"),
            other => panic!("{n}: {other:?} is not flattened"),
        },
        other => panic!("{other:?} is not used by the protocol"),
    }
}

/// The message's fields in wire order, nested structs flattened to dotted names.
fn rows(prefix: &str, f: &Format, registry: &Registry, out: &mut Vec<(String, String, String)>) {
    if let Format::TypeName(n) = f {
        if let ContainerFormat::Struct(fields) = &registry[n] {
            for field in fields {
                let name = if prefix.is_empty() { field.name.clone() } else { format!("{prefix}.{}", field.name) };
                rows(&name, &field.value, registry, out);
            }
            return;
        }
    }
    out.push((prefix.to_owned(), type_name(f), on_the_wire(f, registry)));
}

/// The generated section of WIRE.md.
fn layout() -> String {
    let registry = registry();
    let keys = Keys::new("robot-name").unwrap();
    let mut s = String::new();
    writeln!(s, "{BEGIN}\n").unwrap();
    writeln!(s, "### Keys\n").unwrap();
    writeln!(s, "| key | message | Zenoh encoding |\n|---|---|---|").unwrap();
    for t in Topic::ALL {
        let name = t.message_name();
        let key = keys.key(t).replace("robot-name", "<robot>");
        writeln!(s, "| `{key}` | `{name}` | `{ENCODING_MIME};rig.v{PROTOCOL_MAJOR}.{name}` |").unwrap();
    }
    let mut documented = std::collections::BTreeSet::new();
    for t in Topic::ALL {
        let name = t.message_name();
        if !documented.insert(name) {
            continue; // a second topic of a message type already laid out
        }
        writeln!(s, "\n### `{name}`\n").unwrap();
        writeln!(s, "| # | field | type | on the wire |\n|---|---|---|---|").unwrap();
        writeln!(s, "| 0 | (version) | u8 | 1 byte: {PROTOCOL_MAJOR} |").unwrap();
        let mut fields = Vec::new();
        rows("", &Format::TypeName(name.to_owned()), &registry, &mut fields);
        for (i, (field, ty, wire)) in fields.iter().enumerate() {
            writeln!(s, "| {} | {field} | {ty} | {wire} |", i + 1).unwrap();
        }
    }
    writeln!(s, "\n### Enums\n").unwrap();
    writeln!(s, "| enum | index | variant |\n|---|---|---|").unwrap();
    for (name, c) in &registry {
        if let ContainerFormat::Enum(variants) = c {
            for (index, v) in variants {
                assert!(
                    matches!(v.value, VariantFormat::Unit),
                    "{name}::{}: only unit variants are documented",
                    v.name
                );
                writeln!(s, "| `{name}` | {index} | {} |", v.name).unwrap();
            }
        }
    }
    writeln!(s, "\n{END}").unwrap();
    s
}

#[test]
fn wire_md_layout_is_what_the_types_encode() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/WIRE.md");
    let text = std::fs::read_to_string(path).expect("proto/WIRE.md exists");
    let (start, end) = (text.find(BEGIN).expect("WIRE.md has the BEGIN marker"), text.find(END).expect("END marker"));
    let current = &text[start..end + END.len() + 1];
    let generated = layout();
    if current != generated && std::env::var_os("RIG_BLESS_WIRE").is_some() {
        std::fs::write(path, format!("{}{generated}{}", &text[..start], &text[end + END.len() + 1..])).unwrap();
        return;
    }
    assert!(
        current == generated,
        "proto/WIRE.md's layout differs from the wire types; after a deliberate protocol change run \
         RIG_BLESS_WIRE=1 cargo test -p proto --test wire_doc\n--- generated ---\n{generated}"
    );
}

#[test]
fn the_layout_names_every_enum_variant_with_its_postcard_index() {
    // Independent of the tracer: postcard writes a unit variant as its declaration index.
    let registry = registry();
    let ContainerFormat::Enum(roles) = &registry["Role"] else { panic!("Role is an enum") };
    let names: Vec<_> = roles.values().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["Controller", "PlantSim", "CanBridge", "Rig", "Tool", "Teleop"]);
    let all = [Role::Controller, Role::PlantSim, Role::CanBridge, Role::Rig, Role::Tool, Role::Teleop];
    for (i, role) in all.into_iter().enumerate() {
        assert_eq!(postcard::to_allocvec(&role).unwrap(), [i as u8]);
    }
}
