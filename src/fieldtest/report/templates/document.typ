// fieldtest reports as PDF: walks the same document as document.html.j2.
// The document arrives as data (document.json); every string in it is shown as text,
// never read as markup.
#let doc = json("document.json")

#let navy = rgb("#1f3b73")
#let grey = rgb("#555555")
#let rule = rgb("#c9d3e6")
#let status-colour = (ok: rgb("#1e7d32"), failed: rgb("#b71c1c"))

#set document(title: doc.title, author: "fieldtest " + doc.version)
#set text(font: "DejaVu Sans", size: 9pt, lang: "en")
#set par(leading: 0.55em)
#set page(
  paper: "a4",
  margin: (top: 18mm, bottom: 20mm, x: 15mm),
  header: {
    set text(7.5pt, fill: grey)
    doc.title
    h(1fr)
    "fieldtest " + doc.version
  },
  footer: context {
    set text(7.5pt, fill: grey)
    "generated " + doc.generated
    h(1fr)
    "page " + str(counter(page).get().first()) + " of " + str(counter(page).final().first())
  },
)
#show heading.where(level: 2): it => block(above: 7mm, below: 3mm, sticky: true, width: 100%,
  stroke: (bottom: 0.5pt + rule), inset: (bottom: 1mm), text(12pt, fill: navy, it.body))
#show heading.where(level: 3): it => block(above: 4mm, below: 2mm, sticky: true, text(10pt, it.body))

#let note(body) = text(8pt, fill: grey, body)

#let cell(c) = {
  let body = if c.style == "pre" {
    text(6.5pt, font: "DejaVu Sans Mono", c.text)
  } else if c.style == "ok" or c.style == "failed" {
    text(weight: "bold", fill: status-colour.at(c.style), c.text)
  } else if c.style == "head" {
    text(weight: "bold", c.text)
  } else {
    c.text
  }
  table.cell(
    colspan: c.span,
    align: if c.style == "num" { right } else { left },
    fill: if c.style == "head" { rgb("#eef2f9") } else { none },
    body,
  )
}

#let columns-of(b) = {
  if b.header != none { b.header.len() } else { b.rows.map(r => r.map(c => c.span).sum()).fold(1, calc.max) }
}

#let block-of(b) = {
  if b.kind == "table" {
    set text(7.5pt)
    let head = if b.header != none {
      (table.header(repeat: true, ..b.header.map(h => table.cell(fill: rgb("#eef2f9"), text(weight: "bold", h)))),)
    } else { () }
    block(above: 2mm, below: 4mm, table(
      columns: columns-of(b),
      stroke: 0.5pt + rule,
      inset: (x: 1.5mm, y: 1.1mm),
      ..head,
      ..b.rows.map(row => row.map(cell)).flatten(),
    ))
  } else if b.kind == "figure" {
    block(above: 2mm, below: 5mm, breakable: false, {
      image(b.image, width: 100%)
      v(1mm, weak: true)
      note(b.caption)
    })
  } else if b.kind == "paragraph" {
    if b.note { note(b.text) } else { b.text }
    parbreak()
  } else if b.kind == "items" {
    set text(8pt) if b.warnings
    list(..b.items.map(((lead, body)) => if lead != "" { text(weight: "bold", lead) + ": " + body } else { body }))
  } else if b.kind == "heading" {
    heading(level: 3, b.text)
  }
}

#block(width: 100%, stroke: (bottom: 1.5pt + navy), inset: (bottom: 3mm), below: 8mm, {
  text(17pt, fill: navy, weight: "bold", doc.title)
  v(2mm)
  set text(8.5pt, fill: rgb("#444444"))
  "fieldtest " + doc.version + " · generated " + doc.generated
  for line in doc.meta { linebreak(); line }
  if doc.status != none {
    linebreak()
    "status "
    text(weight: "bold", fill: status-colour.at(if doc.status == "ok" { "ok" } else { "failed" }), doc.status)
  }
})

#for (i, s) in doc.sections.enumerate() {
  heading(level: 2, str(i + 1) + " " + s.title)
  for b in s.blocks { block-of(b) }
}

#v(4mm)
#note("Generated " + doc.generated + " by fieldtest " + doc.version
  + ". Only this timestamp differs between reports built from the same stage outputs.")
