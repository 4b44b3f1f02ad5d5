//! Recipes: the ordered, typed variable lists of data packages.

use super::{
    FieldType, HEADER_LEN, Message, PackageType, RtdeError, RtdeErrorKind, Value, field_type,
    split_list,
};

/// An output or input recipe: the variables of a data package, in order.
///
/// Built once at setup; decoding a package into a preallocated `[Value]` then allocates nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    pub id: u8,
    names: Vec<String>,
    types: Vec<FieldType>,
    offsets: Vec<usize>,
    payload_len: usize,
}

/// Offset of a data package's values from the start of the package: header + recipe id.
const VALUES_OFFSET: usize = HEADER_LEN + 1;

impl Recipe {
    /// A recipe from explicit names and types.
    pub fn new(id: u8, fields: &[(&str, FieldType)]) -> Recipe {
        let mut offsets = Vec::with_capacity(fields.len());
        let mut len = 0;
        for (_, ty) in fields {
            offsets.push(len);
            len += ty.size();
        }
        Recipe {
            id,
            names: fields.iter().map(|(n, _)| (*n).to_owned()).collect(),
            types: fields.iter().map(|(_, t)| *t).collect(),
            offsets,
            payload_len: len,
        }
    }

    /// A recipe from the variables a client asked for and the controller's setup reply.
    ///
    /// A `NOT_FOUND` or `IN_USE` answer (or any name that is not a type) is an error naming the
    /// variable.
    pub fn from_setup_reply(
        package: PackageType,
        recipe_id: u8,
        requested: &str,
        types: &str,
    ) -> Result<Recipe, RtdeError> {
        let names: Vec<&str> = split_list(requested).collect();
        let answers: Vec<&str> = split_list(types).collect();
        let error = |kind| RtdeError {
            package: Some(package),
            offset: VALUES_OFFSET,
            kind,
        };
        if names.len() != answers.len() {
            return Err(error(RtdeErrorKind::VariableCount {
                requested: names.len(),
                answered: answers.len(),
            }));
        }
        let mut fields = Vec::with_capacity(names.len());
        for (name, answer) in names.iter().zip(&answers) {
            match FieldType::from_name(answer) {
                Some(ty) => fields.push((*name, ty)),
                None => {
                    return Err(error(RtdeErrorKind::Variable {
                        name: (*name).to_owned(),
                        answer: (*answer).to_owned(),
                    }));
                }
            }
        }
        Ok(Recipe::new(recipe_id, &fields))
    }

    /// The controller's side of a setup request: the type of each known variable, or
    /// `NOT_FOUND`. Returns the reply's type list and, if every name was known, the recipe.
    pub fn answer_setup(recipe_id: u8, requested: &str) -> (String, Option<Recipe>) {
        let mut answers = Vec::new();
        let mut fields = Vec::new();
        let mut all_found = true;
        for name in split_list(requested) {
            match field_type(name) {
                Some(ty) => {
                    answers.push(ty.name());
                    fields.push((name, ty));
                }
                None => {
                    answers.push("NOT_FOUND");
                    all_found = false;
                }
            }
        }
        let recipe = all_found.then(|| Recipe::new(recipe_id, &fields));
        (answers.join(","), recipe)
    }

    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.names.iter().map(String::as_str)
    }

    pub fn types(&self) -> &[FieldType] {
        &self.types
    }

    /// Index of a variable in this recipe.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Bytes of the values of one data package (after the recipe id).
    pub fn payload_len(&self) -> usize {
        self.payload_len
    }

    /// Zero values of every field, to preallocate the decode target.
    pub fn zero_values(&self) -> Vec<Value> {
        self.types.iter().map(|t| Value::zero(*t)).collect()
    }

    fn check(&self, recipe_id: u8, payload: &[u8]) -> Result<(), RtdeError> {
        let error = |offset, kind| RtdeError {
            package: Some(PackageType::DataPackage),
            offset,
            kind,
        };
        if recipe_id != self.id {
            return Err(error(
                HEADER_LEN,
                RtdeErrorKind::WrongRecipe {
                    expected: self.id,
                    got: recipe_id,
                },
            ));
        }
        if payload.len() < self.payload_len {
            return Err(error(
                VALUES_OFFSET,
                RtdeErrorKind::Truncated {
                    needed: self.payload_len,
                    available: payload.len(),
                },
            ));
        }
        if payload.len() > self.payload_len {
            return Err(error(
                VALUES_OFFSET + self.payload_len,
                RtdeErrorKind::TrailingBytes(payload.len() - self.payload_len),
            ));
        }
        Ok(())
    }

    /// Decodes a data package's values into `values` (length [`Recipe::len`]) without allocating.
    pub fn decode_into(
        &self,
        recipe_id: u8,
        payload: &[u8],
        values: &mut [Value],
    ) -> Result<(), RtdeError> {
        self.check(recipe_id, payload)?;
        for ((value, ty), offset) in values.iter_mut().zip(&self.types).zip(&self.offsets) {
            *value = Value::decode(*ty, &payload[*offset..*offset + ty.size()]);
        }
        Ok(())
    }

    /// Decodes one field of a checked payload (see [`Recipe::decode_into`] for the checks).
    pub fn decode_field(&self, payload: &[u8], index: usize) -> Option<Value> {
        let ty = *self.types.get(index)?;
        let offset = self.offsets[index];
        payload
            .get(offset..offset + ty.size())
            .map(|b| Value::decode(ty, b))
    }

    /// Appends a whole data package with `values` (which must match the recipe's types).
    pub fn encode(&self, values: &[Value], out: &mut Vec<u8>) -> Result<(), RtdeError> {
        let mismatch = |i: usize| RtdeError {
            package: Some(PackageType::DataPackage),
            offset: VALUES_OFFSET + self.offsets.get(i).copied().unwrap_or(self.payload_len),
            kind: RtdeErrorKind::TypeMismatch {
                field: self.names.get(i).cloned().unwrap_or_default(),
                expected: self.types.get(i).map_or("(no field)", |t| t.name()),
            },
        };
        if values.len() != self.types.len() {
            return Err(mismatch(values.len().min(self.types.len())));
        }
        let start = out.len();
        out.extend_from_slice(&[0, 0, PackageType::DataPackage.code(), self.id]);
        for (i, (v, ty)) in values.iter().zip(&self.types).enumerate() {
            if v.field_type() != *ty {
                out.truncate(start);
                return Err(mismatch(i));
            }
            v.encode(out);
        }
        let size = out.len() - start;
        let size16 = u16::try_from(size).map_err(|_| RtdeError {
            package: Some(PackageType::DataPackage),
            offset: 0,
            kind: RtdeErrorKind::TooLong(size),
        })?;
        out[start..start + 2].copy_from_slice(&size16.to_be_bytes());
        Ok(())
    }

    /// The data package message for an encoded values payload.
    pub fn message<'a>(&self, payload: &'a [u8]) -> Message<'a> {
        Message::DataPackage {
            recipe_id: self.id,
            payload,
        }
    }
}

#[cfg(test)]
mod tests;
